#!/bin/bash
# petrel bench, the binary before the change (BEFORE) and with it (AFTER) in
# turn, ROUNDS (10) rounds: static with dsafempc and dpcc-r, 200 actions,
# two threads; then deck-3d with dsafempc, 60 actions. Summaries:
# ../../guidance/bench/summary.py bench, deck.py.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/triangular/bench
export RAYON_NUM_THREADS=2
for r in $(seq 1 ${ROUNDS:-10}); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    for p in dsafempc dpcc-r; do
      $bin bench -s scenarios/static.toml -p $p --actions 200 > $out/static-$p-$b-$r.json 2>/dev/null
    done
    $bin bench -s scenarios/own/deck-3d.toml -p dsafempc --actions 60 > $out/deck-3d-$b-$r.json 2>/dev/null
  done
done
