#!/bin/bash
# The 10 x 4 outcomes of dsafempc with the log-sum-exp's cut-off at exp(-20)
# (BEFORE, main at 4ca50a3) and at exp(-10) (AFTER), the two binaries side
# by side, one projection thread each, the default deadline, on the five
# public scenarios and four of our own (structures and a swarm).
# Then: python3 docs/results/perf-15/cut-off-10/summary.py
# OUT (this folder by default) is where the files go; summary.py takes the
# same folder and the two columns' labels as its arguments.
cd "$(dirname "$0")/../../../.."
dir=${OUT:-docs/results/perf-15/cut-off-10}
mkdir -p $dir/before $dir/after
cfg=docs/results/perf-15/feasible-stop/planners.toml
for s in static dynamic-1 dynamic-2 dynamic-3 turbine-3d own/deck-3d own/jacket-rotor-3d own/swarm-2d own/tower-3d; do
  n=$(basename $s)
  RAYON_NUM_THREADS=1 $BEFORE eval -s scenarios/$s.toml -p dsafempc --seeds 10 --trials 4 --config $cfg -q -o $dir/before/$n--dsafempc.json > /dev/null 2>&1 &
  RAYON_NUM_THREADS=1 $AFTER eval -s scenarios/$s.toml -p dsafempc --seeds 10 --trials 4 --config $cfg -q -o $dir/after/$n--dsafempc.json > /dev/null 2>&1 &
  wait
  echo "$n done $(date +%T)"
done
