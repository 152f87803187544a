#!/bin/bash
# dsafempc (the defaults) at 10 x 4 on our own scenarios, one projection
# thread, two evaluations at a time (as ../../least-violation/run.sh, the
# same config as ../../feasible-stop/): after the noise of a call is drawn
# before it runs.
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=1
cfg=docs/results/perf-15/feasible-stop/planners.toml
out=docs/results/perf-15/reverse/outcomes-own
own() { $BIN eval -s scenarios/own/$1.toml -p dsafempc --seeds 10 --trials 4 --config $cfg -q -o $out/own-$1--dsafempc.json > $out/$1.log 2>&1; }
# 2026-12-22: the pocket runs (no goal reached with either QP before,
# every trial to the step limit) were stopped for time; swarm-2d, deck-3d
# and tower-3d were then run as in the last two lines.
(own jacket-2d; own pocket-2d; own swarm-2d; own deck-3d; own tower-3d) &
(own rotor-gate-2d; own jacket-rotor-3d; own pocket-3d) &
wait
# (own swarm-2d; own deck-3d) & (own tower-3d) & wait
