#!/bin/bash
cd /work/main
export RAYON_NUM_THREADS=2
B='(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))'
for r in 1 2 3; do
  target/release/petrel eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o /tmp/zrt3/eval-$r.json > /tmp/zrt3/eval-$r.log 2>&1
  ZENOH_RUNTIME="$B" target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt3/run-B-$r.log 2>&1
  ZENOH_RUNTIME="$B" TOKIO_WORKER_THREADS=1 target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt3/run-F-$r.log 2>&1
  ZENOH_RUNTIME="$B" target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 --config /tmp/lanes/l2.toml > /tmp/zrt3/run-G-$r.log 2>&1
done
echo done > /tmp/zrt3/DONE
