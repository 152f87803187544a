#!/bin/bash
# dsafempc at 2 seeds x 2 trials, the anytime deadline off (the flights then
# depend on no clock), with the binaries BEFORE and AFTER, on static,
# dynamic-2, turbine-3d and every own scenario; compare.py says whether
# every trial is the same. (The own scenarios were added after the first
# five, with the AFTER binary of 28c81fb.) petrel-*.json: the planner
# `petrel` (global guide) on the three own scenarios dsafempc times out in.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/noise-draw/identical
export RAYON_NUM_THREADS=2
for s in static dynamic-2 turbine-3d own/deck-3d own/jacket-2d own/jacket-rotor-3d own/pocket-2d own/pocket-3d own/rotor-gate-2d own/swarm-2d own/tower-3d own/wall-2d; do
  n=$(basename $s)
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin eval -s scenarios/$s.toml -p dsafempc --seeds 2 --trials 2 --config docs/results/scaling/no-deadline.toml -q -o $out/$n-$b.json > /dev/null 2>&1
  done
done
for s in wall-2d pocket-2d tower-3d; do
  $AFTER eval -s scenarios/own/$s.toml -p petrel --seeds 1 --trials 2 --config docs/results/scaling/no-deadline.toml -q -o $out/petrel-$s.json > /dev/null 2>&1
done
python3 $out/compare.py
