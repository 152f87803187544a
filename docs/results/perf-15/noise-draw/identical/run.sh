#!/bin/bash
# dsafempc at 2 seeds x 2 trials, the anytime deadline off (the flights then
# depend on no clock), with the binaries BEFORE and AFTER, on five
# scenarios; compare.py says whether every trial is the same.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/noise-draw/identical
export RAYON_NUM_THREADS=2
for s in static dynamic-2 turbine-3d own/deck-3d own/jacket-2d; do
  n=$(basename $s)
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin eval -s scenarios/$s.toml -p dsafempc --seeds 2 --trials 2 --config docs/results/scaling/no-deadline.toml -q -o $out/$n-$b.json > /dev/null 2>&1
  done
done
python3 $out/compare.py
