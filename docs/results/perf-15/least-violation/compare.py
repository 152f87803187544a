"""The 10 x 4 outcomes with the structured least-violation QP against the
same runs of the binary before it (../lanes/, 2026-12-22 morning, the same
planner settings): SCGR, collisions / safety violations, failures, the
smallest and the mean per-trial minimum clearance, unsafe plans, steps,
median ms per action."""
import json, os
here = os.path.dirname(os.path.abspath(__file__))
lanes = os.path.join(here, '..', 'lanes')

def row(d):
    tr = d['trials']
    mins = [t['min_clearance'] for t in tr]
    f = ', '.join(f"{k} {v}" for k, v in d['failures'].items() if v and k != 'none') or 'none'
    return (f"{d['scgr']['mean']:.2f} | {d['collisions']} / {d['safety_violations']} | {f} | "
            f"{min(mins):.3f} | {sum(mins) / len(mins):.3f} | {sum(t.get('unsafe_plans', 0) for t in tr)} | "
            f"{sum(t['steps'] for t in tr)} | {d['time_per_action_ms']['median']:.1f}")

print("| scenario | binary | SCGR | coll. / viol. | failures | min clearance | mean min clearance | unsafe plans | steps | median ms |")
print("|---|---|---|---|---|---|---|---|---|---|")
for s in ['static', 'dynamic-1', 'dynamic-2', 'dynamic-3', 'turbine-3d']:
    for label, path in [('before', os.path.join(lanes, 'outcomes-10x4', f'{s}--dsafempc.json')),
                        ('after', os.path.join(here, 'outcomes-10x4', f'{s}--dsafempc.json'))]:
        if os.path.exists(path):
            print(f"| {s} | {label} | {row(json.load(open(path)))} |")
for s, p in [('deck-3d', 'dsafempc'), ('jacket-2d', 'dsafempc'), ('jacket-rotor-3d', 'dsafempc'),
             ('rotor-gate-2d', 'dsafempc'), ('swarm-2d', 'dsafempc'), ('tower-3d', 'dsafempc'),
             ('tower-3d', 'petrel'), ('pocket-2d', 'dsafempc'), ('pocket-3d', 'dsafempc'), ('wall-2d', 'dsafempc')]:
    for label, path in [('before', os.path.join(lanes, 'outcomes-own', f'own-{s}--{p}.json')),
                        ('after', os.path.join(here, 'outcomes-own', f'own-{s}--{p}.json'))]:
        if os.path.exists(path):
            name = s if p == 'dsafempc' else f'{s} ({p})'
            print(f"| own/{name} | {label} | {row(json.load(open(path)))} |")
