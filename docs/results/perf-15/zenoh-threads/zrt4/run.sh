#!/bin/bash
cd /work/main
export RAYON_NUM_THREADS=2
B='(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))'
for r in 1 2 3 4; do
  target/release/petrel eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o /tmp/zrt4/eval-$r.json > /tmp/zrt4/eval-$r.log 2>&1
  env -u ZENOH_RUNTIME target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt4/run-new-$r.log 2>&1
  ZENOH_RUNTIME='(rx: (worker_threads: 2))' target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt4/run-zdefault-$r.log 2>&1
  ZENOH_RUNTIME="$B" target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt4/run-B-$r.log 2>&1
done
