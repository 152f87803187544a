#!/bin/bash
# The replica curve: petrel eval of static's first trial, then petrel run
# --projectors N (N = 0..3) of the same trial, ROUNDS (2) rounds.
cd "$(dirname "$0")/../../../../.."
out=${OUT:-docs/results/perf-15/help/curve}
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
for r in $(seq 1 ${ROUNDS:-2}); do
  $BIN eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/eval-$r.json > /dev/null 2>&1
  line="round $r: eval $(python3 -c "import json;print('%.2f' % json.load(open('$out/eval-$r.json'))['time_per_action_ms']['median'])")"
  for n in 0 1 2 3; do
    $BIN run --scenario scenarios/static.toml --planner dsafempc --projectors $n 2>&1 | grep -v INFO > $out/run-$n-$r.log
    line="$line | $n: $(grep -o 'median [0-9.]* ms' $out/run-$n-$r.log | head -1 | cut -d' ' -f2)"
  done
  echo "$line"
done
