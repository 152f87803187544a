#!/bin/bash
# Per round, in turn: petrel eval of static's first trial (AFTER's binary),
# then petrel run --projectors 1 of the same trial with BEFORE's binary,
# AFTER's, and AFTER's with --drone-via-router; ROUNDS (20) rounds.
# summary.py reads the files.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/help/services
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
run() { "$@" --scenario scenarios/static.toml --planner dsafempc --projectors 1 2>&1 | grep -v INFO; }
for r in $(seq 1 ${ROUNDS:-20}); do
  $AFTER eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/eval-$r.json > /dev/null 2>&1
  run $BEFORE run > $out/run-before-$r.log
  run $AFTER run > $out/run-after-$r.log
  run $AFTER run --drone-via-router > $out/run-after-via-router-$r.log
done
