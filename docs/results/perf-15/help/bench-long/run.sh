#!/bin/bash
# petrel bench of dsafempc on static, 400 actions, BEFORE's binary and
# AFTER's in turn, ROUNDS (20) rounds, two threads.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/help/bench-long
export RAYON_NUM_THREADS=2
for r in $(seq 1 ${ROUNDS:-20}); do
  for b in before after; do
    bin=$BEFORE; [ $b = after ] && bin=$AFTER
    $bin bench -s scenarios/static.toml -p dsafempc --actions 400 > $out/$b-$r.json 2>/dev/null
  done
done
python3 - "$out" <<'PY' > $out/summary.txt
import json, statistics, sys
d = sys.argv[1]; rs = range(1, 21)
m = lambda f: json.load(open(f))['time_per_action_ms']['median']
b = [m(f'{d}/before-{r}.json') for r in rs]; a = [m(f'{d}/after-{r}.json') for r in rs]
for r, x, y in zip(rs, b, a): print(f'| {r} | {x:.2f} | {y:.2f} | {y/x:.3f} |')
q = [y / x for x, y in zip(b, a)]
print(f'before median {statistics.median(b):.2f}, after {statistics.median(a):.2f}; after/before pair by pair: median {statistics.median(q):.3f}, {sum(v < 1 for v in q)} of {len(q)} below 1')
PY
