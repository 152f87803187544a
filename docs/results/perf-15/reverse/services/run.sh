#!/bin/bash
# The services against petrel eval of the same trial (static, seed 0 trial
# 0), ROUNDS rounds: eval, then petrel run with 1 replica (each call's
# reverse process on the replica, the default), 1 replica one projection
# batch a denoising step (--projection-per-step), 0 (the sampler projects),
# 2 and 3 replicas.
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
out=docs/results/perf-15/reverse/services
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
for r in $(seq 1 ${ROUNDS:-2}); do
  $BIN eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/eval-$r.json > /dev/null 2>&1
  $BIN run --scenario scenarios/static.toml --planner dsafempc --projectors 1 > $out/run-1-$r.log 2>&1
  $BIN run --scenario scenarios/static.toml --planner dsafempc --projectors 1 --projection-per-step > $out/run-1step-$r.log 2>&1
  for n in 0 2 3; do
    $BIN run --scenario scenarios/static.toml --planner dsafempc --projectors $n > $out/run-$n-$r.log 2>&1
  done
done
