#!/bin/bash
# dsafempc, anytime deadline off (plans that do not depend on the machine's
# speed), 10 seeds x 4 trials on the five public scenarios, two threads,
# with the binary AFTER: into default/ with the default settings (Clarabel's
# least-violation QP) and into structured/ with structured.toml (the
# structured solver's L1 one). ../../triangular/outcomes/ are the same
# command's runs with the binary of main before the change. compare.py:
# SCGR, violations, clearances, and flights the same to the bit.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/l1/outcomes
export RAYON_NUM_THREADS=2
mkdir -p $out/default $out/structured
for s in static dynamic-1 dynamic-2 dynamic-3 turbine-3d; do
  [ -n "$SKIP_DEFAULT" ] || $AFTER eval -s scenarios/$s.toml -p dsafempc --seeds 10 --trials 4 --config docs/results/scaling/no-deadline.toml -q -o $out/default/$s.json > /dev/null 2>&1 || echo "$s default failed"
  $AFTER eval -s scenarios/$s.toml -p dsafempc --seeds 10 --trials 4 --config $out/structured.toml -q -o $out/structured/$s.json > /dev/null 2>&1 || echo "$s structured failed"
done
python3 $out/compare.py
