#!/bin/bash
# dsafempc on the project's own scenarios (scenarios/own/), 2 seeds x 2
# trials, the deadline off and the structured least-violation QP (../outcomes/structured.toml), two threads, with the binary BIN: each
# scenario's outcome line into summary.txt.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/l1/own
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=2
for f in scenarios/own/*.toml; do
  s=$(basename $f .toml)
  $BIN eval -s $f -p dsafempc --seeds 2 --trials 2 --config docs/results/perf-15/l1/outcomes/structured.toml -q -o $out/$s.json > /dev/null 2>&1 || echo "$s failed"
  python3 -c "
import json;d=json.load(open('$out/$s.json'));t=d['trials']
print('$s: SCGR %.2f, GR %.2f, collisions %d, violations %d, smallest clearance %.3f, flights %d' % (d['scgr']['mean'], d['gr']['mean'], d['collisions'], d['safety_violations'], min(x['min_clearance'] for x in t), len(t)))"
done
