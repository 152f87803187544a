#!/bin/bash
# petrel run static 1 replica under zenoh runtime layouts, alternated
cd /work/main
export RAYON_NUM_THREADS=2
A=''
B='(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))'
C='(rx: (worker_threads: 1))'
for r in 1 2 3; do
  target/release/petrel eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o /tmp/zrt/eval-$r.json > /tmp/zrt/eval-$r.log 2>&1
  for v in A B C; do
    val="${!v}"
    if [ -z "$val" ]; then env -u ZENOH_RUNTIME target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt/run-$v-$r.log 2>&1
    else ZENOH_RUNTIME="$val" target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt/run-$v-$r.log 2>&1; fi
  done
done
