"""Whether run.sh's before and after evaluations are the same flights, every
number but the times."""
import json, os
os.chdir(os.path.dirname(os.path.abspath(__file__)))
def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items()
                if not ('time' in k or k.endswith('_ms') or 'latency' in k)}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x
for s in ['static', 'dynamic-1', 'dynamic-2', 'dynamic-3', 'turbine-3d']:
    a, b = (json.load(open(f'{s}-{k}.json')) for k in ['before', 'after'])
    same = strip(a) == strip(b)
    print(f"{s}: {'the same to the bit' if same else 'DIFFERENT'}; SCGR {b['scgr']}, "
          f"collisions {b['collisions']}, violations {b['safety_violations']}, "
          f"flights {len(b['trials'])}, smallest clearance {min(t['min_clearance'] for t in b['trials']):.3f}")
