#!/bin/bash
# petrel bench, the binary of 857b934 (BEFORE) and of 214581a (AFTER) in
# turn: static with dsafempc and dpcc-r (200 actions), then own/deck-3d
# with dsafempc (60 actions): ROUNDS (20) rounds of static, eight of
# deck-3d, two threads. summary.py reads them (summary.txt).
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/guidance/bench
export RAYON_NUM_THREADS=2
for r in $(seq 1 ${ROUNDS:-20}); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    for p in dsafempc dpcc-r; do
      $bin bench -s scenarios/static.toml -p $p --actions 200 > $out/static-$p-$b-$r.json 2>/dev/null
    done
  done
done
for r in $(seq 1 8); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin bench -s scenarios/own/deck-3d.toml -p dsafempc --actions 60 > $out/deck-3d-$b-$r.json 2>/dev/null
  done
done
