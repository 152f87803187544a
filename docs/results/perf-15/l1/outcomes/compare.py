"""run.sh's evaluations: main before the change (../../triangular/outcomes),
the change with the default settings (default/) and with the structured
least-violation QP (structured/): outcomes per scenario, and how many flights
are the same to the bit as main's (every number but the times)."""
import json, os, statistics
os.chdir(os.path.dirname(os.path.abspath(__file__)))
def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items()
                if not ('time' in k or k.endswith('_ms') or 'latency' in k)}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x
print('| scenario | run | SCGR | collisions | violations | smallest clearance | mean of the trials\' smallest | steps | unsafe plans | flights the same as main |')
print('|---|---|---|---|---|---|---|---|---|---|')
for s in ['static', 'dynamic-1', 'dynamic-2', 'dynamic-3', 'turbine-3d']:
    base = f'../../triangular/outcomes/{s}.json'
    if not os.path.exists(base):
        continue
    a = json.load(open(base))
    for name, path in [('main', base), ('default', f'default/{s}.json'), ('structured', f'structured/{s}.json')]:
        if not os.path.exists(path):
            continue
        b = json.load(open(path))
        ta, tb = a['trials'], b['trials']
        same = sum(strip(x) == strip(y) for x, y in zip(ta, tb))
        f = lambda t, k: min(x[k] for x in t)
        m = lambda t, k: statistics.mean(x[k] for x in t)
        tot = lambda t, k: sum(x[k] for x in t)
        print(f"| {s} | {name} | {b['scgr']['mean']:.3f} | {b['collisions']} | {b['safety_violations']} | "
              f"{f(tb,'min_clearance'):.4f} | {m(tb,'min_clearance'):.4f} | {tot(tb,'steps')} | "
              f"{tot(tb,'unsafe_plans')} | {same} of {len(tb)} |")
