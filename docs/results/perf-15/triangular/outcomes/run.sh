#!/bin/bash
# dsafempc with the anytime deadline off (plans that do not depend on the
# machine's speed), 10 seeds x 4 trials on the five public scenarios, two
# threads, with the binary AFTER; the runs before the change are
# ../../help/identical/*-after.json (the binary of fb0040b's code, the same
# command). compare.py: SCGR, violations, clearances.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/triangular/outcomes
export RAYON_NUM_THREADS=2
for s in static dynamic-1 dynamic-2 dynamic-3 turbine-3d; do
  $AFTER eval -s scenarios/$s.toml -p dsafempc --seeds 10 --trials 4 --config docs/results/scaling/no-deadline.toml -q -o $out/$s.json > /dev/null 2>&1 || echo "$s failed"
done
python3 $out/compare.py
