#!/bin/bash
# dsafempc at 2 seeds x 2 trials, the anytime deadline off (the flights then
# depend on no clock), with the binary AFTER, on static, dynamic-2,
# turbine-3d and every own scenario; compare.py says whether every trial is
# the same as the flights of main before this change, committed in
# ../../noise-draw/identical/*-after.json (the same command, c5f570d's
# arithmetic).
cd "$(dirname "$0")/../../../../.."
out=${OUT:-docs/results/perf-15/three-pass/identical}
export RAYON_NUM_THREADS=2
for s in static dynamic-2 turbine-3d own/deck-3d own/jacket-2d own/jacket-rotor-3d own/pocket-2d own/pocket-3d own/rotor-gate-2d own/swarm-2d own/tower-3d own/wall-2d; do
  n=$(basename $s)
  $AFTER eval -s scenarios/$s.toml -p dsafempc --seeds 2 --trials 2 --config docs/results/scaling/no-deadline.toml -q -o $out/$n.json > /dev/null 2>&1
  echo "$n done"
done
python3 docs/results/perf-15/three-pass/identical/compare.py $out
