#!/bin/bash
# dsafempc at 10 x 4 on the five public scenarios, one projection thread,
# two evaluations at a time: the defaults (Clarabel's least-violation QP;
# the noise of a call now drawn before it runs) under
# ../../feasible-stop/planners.toml, and the structured least-violation QP
# (its step-length fix included) under ../../least-violation/planners.toml.
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=1
out=docs/results/perf-15/reverse/outcomes-10x4
fs=docs/results/perf-15/feasible-stop/planners.toml
lv=docs/results/perf-15/least-violation/planners.toml
one() { $BIN eval -s scenarios/$1.toml -p dsafempc --seeds 10 --trials 4 --config $2 -q -o $out/$1--$3.json > $out/$1--$3.log 2>&1; }
(for s in static dynamic-1 dynamic-2 dynamic-3 turbine-3d; do one $s $fs default; done) &
(for s in static dynamic-1 dynamic-2 dynamic-3 turbine-3d; do one $s $lv structured; done) &
wait
