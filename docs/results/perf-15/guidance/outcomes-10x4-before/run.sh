#!/bin/bash
# The same protocol as ../outcomes-10x4/run.sh, run with the binary of
# 857b934 (before the guidance change) right after it, on the same machine
# (BIN=/path/to/that/petrel).
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=1
out=docs/results/perf-15/guidance/outcomes-10x4-before
fs=docs/results/perf-15/feasible-stop/planners.toml
one() { $BIN eval -s scenarios/$1.toml -p dsafempc --seeds 10 --trials 4 --config $fs -q -o $out/$1--default.json > $out/$1--default.log 2>&1; }
(for s in static dynamic-1 dynamic-2; do one $s; done) &
(for s in dynamic-3 turbine-3d; do one $s; done) &
wait
