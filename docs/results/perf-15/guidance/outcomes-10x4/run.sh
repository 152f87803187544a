#!/bin/bash
# dsafempc at 10 x 4 on the five public scenarios with the guidance of
# 2026-12-23 evening (one division a term, the violated steps fused), one
# projection thread, two evaluations at a time, under the same planners
# file as ../../reverse/outcomes-10x4/*--default.json (the comparison).
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=1
out=docs/results/perf-15/guidance/outcomes-10x4
fs=docs/results/perf-15/feasible-stop/planners.toml
one() { $BIN eval -s scenarios/$1.toml -p dsafempc --seeds 10 --trials 4 --config $fs -q -o $out/$1--default.json > $out/$1--default.log 2>&1; }
(for s in static dynamic-1 dynamic-2; do one $s; done) &
(for s in dynamic-3 turbine-3d; do one $s; done) &
wait
