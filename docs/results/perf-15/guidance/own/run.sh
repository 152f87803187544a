#!/bin/bash
# dsafempc-nd (one projection thread, deadline off) at 2 seeds x 1 trial
# on every scenario of scenarios/own/, two at a time, with BIN.
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=1
out=docs/results/perf-15/guidance/own
fs=docs/results/perf-15/feasible-stop/planners.toml
one() { $BIN eval -s scenarios/own/$1.toml -p dsafempc-nd --seeds 2 --trials 1 --config $fs -q -o $out/$1.json > /dev/null 2>&1 || echo "$1 failed"; }
(for s in deck-3d jacket-2d jacket-rotor-3d pocket-2d; do one $s; done) &
(for s in pocket-3d rotor-gate-2d swarm-2d tower-3d wall-2d; do one $s; done) &
wait
