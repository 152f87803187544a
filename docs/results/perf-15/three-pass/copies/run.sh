#!/bin/bash
# The shares' copies (BEFORE = fc4bd9b, AFTER = the change) in turn, ROUNDS
# (6) rounds: petrel eval and petrel run (1 replica) of static's first
# trial, and petrel bench of dsafempc on static (200 actions).
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/three-pass/copies
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
mkdir -p $out/services $out/bench
for r in $(seq 1 ${ROUNDS:-6}); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/services/eval-$b-$r.json > /dev/null 2>&1
    $bin run --scenario scenarios/static.toml --planner dsafempc --projectors 1 --report /tmp/copies-run > $out/services/run-$b-$r.log 2>&1
    $bin bench -s scenarios/static.toml -p dsafempc --actions 200 > $out/bench/static-dsafempc-$b-$r.json 2>/dev/null
  done
  echo "round $r done"
done
