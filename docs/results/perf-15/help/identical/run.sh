#!/bin/bash
# dsafempc with the anytime deadline off (plans that do not depend on the
# machine's speed) at 10 x 4 on the five public scenarios, two threads
# (the shares and the help between them at work), with BEFORE's binary and
# AFTER's; compare.py says whether every flight is the same to the bit.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/help/identical
export RAYON_NUM_THREADS=2
for s in static dynamic-1 dynamic-2 dynamic-3 turbine-3d; do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin eval -s scenarios/$s.toml -p dsafempc --seeds 10 --trials 4 --config docs/results/scaling/no-deadline.toml -q -o $out/$s-$b.json > /dev/null 2>&1 || echo "$s $b failed"
  done
done
python3 $out/compare.py
