"""The 10 x 4 outcomes of run.sh, before (exp(-20)) and after (exp(-10)),
scenario by scenario, and the paired per-trial differences of the smallest
clearance (after - before, mean and its standard error)."""
import glob, json, os, statistics as st
os.chdir(os.path.dirname(os.path.abspath(__file__)))
print('| scenario | cut-off | SCGR | collisions / violations | failures | min clearance (m) | mean of the trials\' min (m) | unsafe plans | steps | median ms/action | deadline plans |')
print('|---|---|---|---|---|---|---|---|---|---|---|')
pairs = []
for f in sorted(glob.glob('after/*.json')):
    name = os.path.basename(f).split('--')[0]
    if not os.path.exists(f'before/{name}--dsafempc.json'):
        continue
    runs = {}
    for label, d in [('exp(-20)', 'before'), ('exp(-10)', 'after')]:
        r = json.load(open(f'{d}/{name}--dsafempc.json'))
        t = r['trials']
        runs[label] = {(x['seed'], x['trial']): x for x in t}
        fails = {k: v for k, v in r['failures'].items() if k != 'none' and v}
        print(f"| {name} | {label} | {r['scgr']['mean']:.2f} | {r['collisions']} / {r['safety_violations']} | "
              f"{', '.join(f'{k} {v}' for k, v in fails.items()) or 'none'} | {min(x['min_clearance'] for x in t):.3f} | "
              f"{st.mean(x['min_clearance'] for x in t):.3f} | {sum(x['unsafe_plans'] for x in t)} | {sum(x['steps'] for x in t)} | "
              f"{r['time_per_action_ms']['median']:.1f} | {sum(x.get('deadline_plans', 0) for x in t)} |")
    b, a = runs['exp(-20)'], runs['exp(-10)']
    diff = [a[k]['min_clearance'] - b[k]['min_clearance'] for k in sorted(b) if k in a]
    same = sum(a[k]['steps'] == b[k]['steps'] and a[k]['min_clearance'] == b[k]['min_clearance'] for k in b if k in a)
    se = st.stdev(diff) / len(diff) ** 0.5 if len(diff) > 1 else float('nan')
    pairs.append(f'{name} {st.mean(diff):+.4f} ± {se:.4f} m ({same} of {len(diff)} trials the same)')
print()
print('Paired per-trial smallest clearance, after - before: ' + '; '.join(pairs))
