#!/bin/bash
# petrel run static 1 replica under zenoh runtime layouts, alternated
cd /work/main
export RAYON_NUM_THREADS=2
A=''
B='(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app))'
D='(rx: (handover: app), acc: (handover: app), tx: (handover: app), net: (handover: app), app: (worker_threads: 2))'
E='(rx: (handover: app))'
for r in 1 2 3; do
  target/release/petrel eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o /tmp/zrt2/eval-$r.json > /tmp/zrt2/eval-$r.log 2>&1
  for v in A B D E; do
    val="${!v}"
    if [ -z "$val" ]; then env -u ZENOH_RUNTIME target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt2/run-$v-$r.log 2>&1
    else ZENOH_RUNTIME="$val" target/release/petrel run -s scenarios/static.toml -p dsafempc --projectors 1 > /tmp/zrt2/run-$v-$r.log 2>&1; fi
  done
done
