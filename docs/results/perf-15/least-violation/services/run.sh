#!/bin/bash
# The services against petrel eval of the same trial (static, seed 0 trial
# 0), two rounds: eval, then petrel run with 0 (the sampler projects), 1, 2
# and 3 projection replicas.
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
out=docs/results/perf-15/least-violation/services
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
for r in 1 2; do
  $BIN eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/eval-$r.json > /dev/null 2>&1
  for n in 1 0 2 3; do
    $BIN run --scenario scenarios/static.toml --planner dsafempc --projectors $n > $out/run-$n-$r.log 2>&1
  done
done
