"""run.sh's evaluations against the same command's before the change
(../../help/identical/*-after.json): outcomes per scenario, and how many
flights are the same to the bit (every number but the times)."""
import json, os, statistics
os.chdir(os.path.dirname(os.path.abspath(__file__)))
def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items()
                if not ('time' in k or k.endswith('_ms') or 'latency' in k)}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x
print('| scenario | SCGR before / after | collisions | violations | smallest clearance | mean of the trials\' smallest | steps | unsafe plans | flights the same |')
print('|---|---|---|---|---|---|---|---|---|')
for s in ['static', 'dynamic-1', 'dynamic-2', 'dynamic-3', 'turbine-3d']:
    if not os.path.exists(f'{s}.json'):
        continue
    a = json.load(open(f'../../help/identical/{s}-after.json'))
    b = json.load(open(f'{s}.json'))
    ta, tb = a['trials'], b['trials']
    same = sum(strip(x) == strip(y) for x, y in zip(ta, tb))
    f = lambda t, k: min(x[k] for x in t)
    m = lambda t, k: statistics.mean(x[k] for x in t)
    tot = lambda t, k: sum(x[k] for x in t)
    print(f"| {s} | {a['scgr']['mean']:.3f} / {b['scgr']['mean']:.3f} | {a['collisions']} / {b['collisions']} | "
          f"{a['safety_violations']} / {b['safety_violations']} | {f(ta,'min_clearance'):.3f} / {f(tb,'min_clearance'):.3f} | "
          f"{m(ta,'min_clearance'):.3f} / {m(tb,'min_clearance'):.3f} | {tot(ta,'steps')} / {tot(tb,'steps')} | "
          f"{tot(ta,'unsafe_plans')} / {tot(tb,'unsafe_plans')} | {same} of {len(tb)} |")
