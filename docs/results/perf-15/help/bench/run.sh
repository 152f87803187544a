#!/bin/bash
# petrel bench, the binary before the change (BEFORE) and with it (AFTER) in
# turn, ROUNDS (12) rounds: static with dsafempc and dpcc-r, 200 actions,
# two threads. ../summary.py reads them.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/help/bench
export RAYON_NUM_THREADS=2
for r in $(seq 1 ${ROUNDS:-12}); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    for p in dsafempc dpcc-r; do
      $bin bench -s scenarios/static.toml -p $p --actions 200 > $out/static-$p-$b-$r.json 2>/dev/null
    done
  done
done
