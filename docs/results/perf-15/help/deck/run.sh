#!/bin/bash
# petrel bench of dsafempc on own/deck-3d (100 static spheres in 3D), 60
# actions, BEFORE's binary and AFTER's in turn, ROUNDS (8) rounds.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/help/deck
export RAYON_NUM_THREADS=2
for r in $(seq 1 ${ROUNDS:-8}); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin bench -s scenarios/own/deck-3d.toml -p dsafempc --actions 60 > $out/deck-3d-$b-$r.json 2>/dev/null
  done
done
