#!/bin/bash
# the final binary: dsafempc and dpcc-r in turn on static (200 actions), 6 pairs; then deck-3d, 2 rounds each
cd /work/main
export RAYON_NUM_THREADS=2
for r in 1 2 3 4 5 6; do
  target/release/petrel bench --scenario scenarios/static.toml --planner dsafempc --actions 200 >> /tmp/fin/static-dsafempc.jsonl 2>/dev/null
  target/release/petrel bench --scenario scenarios/static.toml --planner dpcc-r --actions 200 >> /tmp/fin/static-dpcc-r.jsonl 2>/dev/null
done
for r in 1 2; do
  target/release/petrel bench --scenario scenarios/own/deck-3d.toml --planner dsafempc --actions 60 >> /tmp/fin/deck-dsafempc.jsonl 2>/dev/null
  target/release/petrel bench --scenario scenarios/own/deck-3d.toml --planner dpcc-r --actions 60 >> /tmp/fin/deck-dpcc-r.jsonl 2>/dev/null
done
