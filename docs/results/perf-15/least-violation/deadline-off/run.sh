#!/bin/bash
# dsafempc with the deadline off (plans that do not depend on the machine's
# speed) at 10 x 4 on turbine-3d and dynamic-2, the binary before the
# structured least-violation QP (BEFORE, 2197549) and after (AFTER, d0edd0a).
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/least-violation/deadline-off
cfg=docs/results/perf-15/feasible-stop/planners.toml
export RAYON_NUM_THREADS=1
one() { $1 eval -s scenarios/$2.toml -p dsafempc-nd --seeds 10 --trials 4 --config $cfg -q -o $out/$2--$3.json > $out/$2--$3.log 2>&1; }
(one $BEFORE turbine-3d before; one $BEFORE dynamic-2 before) &
(one $AFTER turbine-3d after; one $AFTER dynamic-2 after) &
wait
