#!/bin/bash
# Before (BEFORE, main before this change) and after (AFTER) in turn,
# ROUNDS (10) rounds, two threads:
#  - services: petrel eval and petrel run (1 replica) of the same trial,
#    each binary's (services-<b>-<r>.{json,log});
#  - bench: static with dsafempc and dpcc-r, 200 actions, and deck-3d with
#    dsafempc, 60 actions (bench/<scenario>-<planner>-<b>-<r>.json).
# Summary: summary.py. OUT (this folder by default) is where the files go
# (summary.py takes the same folder as its argument).
cd "$(dirname "$0")/../../../.."
out=${OUT:-docs/results/perf-15/three-pass}
export RAYON_NUM_THREADS=2 PATH=$HOME/.local/zenohd/bin:$PATH
mkdir -p $out/services $out/bench
for r in $(seq 1 ${ROUNDS:-10}); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/services/eval-$b-$r.json > /dev/null 2>&1
    $bin run --scenario scenarios/static.toml --planner dsafempc --projectors 1 --report /tmp/perf-15-run > $out/services/run-$b-$r.log 2>&1
    for p in dsafempc dpcc-r; do
      $bin bench -s scenarios/static.toml -p $p --actions 200 > $out/bench/static-$p-$b-$r.json 2>/dev/null
    done
    $bin bench -s scenarios/own/deck-3d.toml -p dsafempc --actions 60 > $out/bench/deck-3d-dsafempc-$b-$r.json 2>/dev/null
  done
  echo "round $r done"
done
