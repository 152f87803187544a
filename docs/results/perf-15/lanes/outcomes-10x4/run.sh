#!/bin/bash
# dsafempc at 10 x 4 on the five public scenarios, one projection thread, two evaluations at a time
cd /work/main
export RAYON_NUM_THREADS=1
cfg=docs/results/perf-15/feasible-stop/planners.toml
one() { target/release/petrel eval -s scenarios/$1.toml -p dsafempc --seeds 10 --trials 4 --config $cfg -q -o /tmp/o104/$1--dsafempc.json > /tmp/o104/$1.log 2>&1; }
(one static; one dynamic-2; one turbine-3d) &
(one dynamic-1; one dynamic-3) &
wait
echo done > /tmp/o104/DONE
