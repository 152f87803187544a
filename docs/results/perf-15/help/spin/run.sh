#!/bin/bash
# Whether idle cores between a replica's calls cost it: per round, eval and
# run --projectors 1 of static's first trial as usual, then both again with
# two lowest-priority busy loops keeping the cores from idling (they run only
# when nothing else wants the core). ROUNDS (5) rounds.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/help/spin
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
pair() {
  $BIN eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/eval-$1.json > /dev/null 2>&1
  $BIN run --scenario scenarios/static.toml --planner dsafempc --projectors 1 2>&1 | grep -v INFO > $out/run-$1.log
  e=$(python3 -c "import json;print('%.2f' % json.load(open('$out/eval-$1.json'))['time_per_action_ms']['median'])")
  m=$(grep -o 'median [0-9.]* ms' $out/run-$1.log | head -1 | cut -d' ' -f2)
  echo "$1: eval $e run $m ratio $(python3 -c "print(round($m/$e,2))")"
}
for r in $(seq 1 ${ROUNDS:-5}); do
  pair plain-$r
  pids=""; for c in 1 2; do chrt --idle 0 sh -c 'while :; do :; done' & pids="$pids $!"; done
  pair spin-$r
  kill $pids; wait $pids 2>/dev/null
done
