#!/bin/bash
# After the fix of the relaxed rows' step (the commit after 5661d23), with
# the deadline off (plans independent of the machine's speed), 10 x 4:
# turbine-3d and own/tower-3d with `least_violation = "structured"`, and
# own/tower-3d with the default (Clarabel's L1 QP). 2026-12-22: only
# turbine-3d finished; the tower-3d runs were stopped at the session's end.
cd "$(dirname "$0")/../../../../.."
BIN=${BIN:-target/release/petrel}
out=docs/results/perf-15/least-violation/fixed
export RAYON_NUM_THREADS=1
lv=docs/results/perf-15/least-violation/planners.toml
fs=docs/results/perf-15/feasible-stop/planners.toml
$BIN eval -s scenarios/turbine-3d.toml -p dsafempc-nd --seeds 10 --trials 4 --config $lv -q -o $out/turbine-3d--structured.json > $out/turbine-3d--structured.log 2>&1 &
$BIN eval -s scenarios/own/tower-3d.toml -p dsafempc-nd --seeds 10 --trials 4 --config $lv -q -o $out/tower-3d--structured.json > $out/tower-3d--structured.log 2>&1 &
$BIN eval -s scenarios/own/tower-3d.toml -p dsafempc-nd --seeds 10 --trials 4 --config $fs -q -o $out/tower-3d--clarabel.json > $out/tower-3d--clarabel.log 2>&1 &
wait
