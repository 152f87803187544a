#!/bin/bash
# petrel bench, dsafempc and dpcc-r in turn: static (200 actions, six pairs)
# and own/deck-3d (60 actions, four pairs); two threads.
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
out=docs/results/perf-15/least-violation/final-bench
export RAYON_NUM_THREADS=2
for r in 1 2 3 4 5 6; do
  for p in dsafempc dpcc-r; do
    $BIN bench --scenario scenarios/static.toml --planner $p --actions 200 > $out/static-$p-$r.json 2>/dev/null
  done
done
for r in 1 2 3 4; do
  for p in dsafempc dpcc-r; do
    $BIN bench --scenario scenarios/own/deck-3d.toml --planner $p --actions 60 > $out/deck-$p-$r.json 2>/dev/null
  done
done
