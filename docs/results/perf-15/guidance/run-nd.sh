#!/bin/bash
# dsafempc-nd (dsafempc, one projection thread, the anytime deadline off:
# plans that do not depend on the machine's speed) at 10 x 4 on the five
# public scenarios, two evaluations at a time, with the binary BIN into
# OUT: once with the binary of 857b934 (before the guidance change), once
# with the change (nd-before/, nd-after/).
cd "$(dirname "$0")/../../../.."
BIN=${BIN:-target/release/petrel}
OUT=${OUT:?the output folder}
export RAYON_NUM_THREADS=1
mkdir -p $OUT
fs=docs/results/perf-15/feasible-stop/planners.toml
one() { $BIN eval -s scenarios/$1.toml -p dsafempc-nd --seeds 10 --trials 4 --config $fs -q -o $OUT/$1.json > /dev/null 2>&1 || echo "$1 failed"; }
(for s in static dynamic-1 dynamic-2; do one $s; done) &
(for s in dynamic-3 turbine-3d; do one $s; done) &
wait
