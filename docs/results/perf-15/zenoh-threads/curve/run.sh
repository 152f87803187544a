#!/bin/bash
# the replica curve with the final binary (zenoh's runtimes on one thread by default), two rounds
cd /work/main
export RAYON_NUM_THREADS=2
unset ZENOH_RUNTIME
for r in 1 2; do
  target/release/petrel eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o /tmp/curve/eval-$r.json > /tmp/curve/eval-$r.log 2>&1
  for n in 0 1 2 3; do
    target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors $n > /tmp/curve/run-$n-$r.log 2>&1
  done
  ZENOH_RUNTIME='(rx: (worker_threads: 2))' target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/curve/run-1-zenoh-default-$r.log 2>&1
done
echo done > /tmp/curve/DONE
