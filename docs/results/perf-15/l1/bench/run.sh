#!/bin/bash
# petrel bench with the binary BIN, Clarabel's least-violation QP
# (clarabel.toml: "before") and the structured solver's (the default:
# "after") in turn, ROUNDS (10) rounds: static with dsafempc and dpcc-r, 200
# actions; deck-3d with dsafempc, 60 actions; two threads. Summaries:
# ../../guidance/bench/summary.py bench (static), deck.py.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/l1/bench
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=2
for r in $(seq 1 ${ROUNDS:-10}); do
  for b in before after; do
    cfg=(); [ $b = before ] && cfg=(--config $out/clarabel.toml)
    for p in dsafempc dpcc-r; do
      $BIN bench -s scenarios/static.toml -p $p --actions 200 "${cfg[@]}" > $out/static-$p-$b-$r.json 2>/dev/null
    done
    $BIN bench -s scenarios/own/deck-3d.toml -p dsafempc --actions 60 "${cfg[@]}" > $out/deck-3d-$b-$r.json 2>/dev/null
  done
done
