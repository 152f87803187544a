#!/bin/bash
# dsafempc at 10 x 4 on the project's own scenarios, one projection thread, two evaluations at a time
cd /work/main
export RAYON_NUM_THREADS=1
cfg=docs/results/perf-15/feasible-stop/planners.toml
one() { target/release/petrel eval -s scenarios/own/$1.toml -p dsafempc --seeds 10 --trials 4 --config $cfg -q -o /tmp/own104/own-$1--dsafempc.json > /tmp/own104/$1.log 2>&1; }
(one tower-3d; one jacket-2d; one pocket-2d; one wall-2d) &
(one deck-3d; one jacket-rotor-3d; one rotor-gate-2d; one swarm-2d; one pocket-3d) &
wait
echo done > /tmp/own104/DONE
