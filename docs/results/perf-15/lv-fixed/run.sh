#!/bin/bash
# The structured least-violation QP against the default at 10 x 4, deadline
# off (planners.toml), two evaluations at a time: the five public scenarios
# with it (the default's are ../guidance/nd-after/, the same binary).
cd "$(dirname "$0")/../../../.."
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=1
out=docs/results/perf-15/lv-fixed
fs=$out/planners.toml
one() { $BIN eval -s scenarios/$1.toml -p $2 --seeds 10 --trials 4 --config $fs -q -o $out/$(basename $1)--$2.json > /dev/null 2>&1 || echo "$1 $2 failed"; }
(for s in static dynamic-1 dynamic-2; do one $s dsafempc-lv-nd; done) &
(for s in dynamic-3 turbine-3d; do one $s dsafempc-lv-nd; done) &
wait
