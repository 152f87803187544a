#!/bin/bash
# petrel eval and petrel run (1 replica) of the same trial in turn, ROUNDS
# rounds; PLANNER dsafempc by default (the petrel/ folder: PLANNER=petrel).
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
P=${PLANNER:-dsafempc}
out=${OUT:-docs/results/perf-15/reverse/pairs}
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
for r in $(seq 1 ${ROUNDS:-6}); do
  $BIN eval -s scenarios/static.toml -p $P --seeds 1 --trials 1 -q -o $out/eval-$r.json > /dev/null 2>&1
  $BIN run --scenario scenarios/static.toml --planner $P --projectors 1 > $out/run-$r.log 2>&1
  e=$(python3 -c "import json;print(json.load(open('$out/eval-$r.json'))['time_per_action_ms']['median'])")
  m=$(grep -o 'median [0-9.]* ms' $out/run-$r.log | head -1 | cut -d' ' -f2)
  echo "$r eval $e run $m ratio $(python3 -c "print(round($m/$e,3))")"
done
