"""The 10 x 4 outcomes of run.sh, before (exp(-20)) and after (exp(-10)),
scenario by scenario, and the paired per-trial differences of the smallest
clearance (after - before, mean and its standard error).

python3 summary.py [FOLDER [BEFORE_LABEL AFTER_LABEL]]: another run.sh
folder (OUT), its columns labelled (by default this folder's)."""
import glob, json, os, sys, statistics as st
os.chdir(sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__)))
before_label, after_label = sys.argv[2:4] if len(sys.argv) > 3 else ('exp(-20)', 'exp(-10)')
print(f'| scenario | {"cut-off" if len(sys.argv) < 4 else "binary"} | SCGR | collisions / violations | failures | min clearance (m) | mean of the trials\' min (m) | unsafe plans | steps | median ms/action | deadline plans |')
print('|---|---|---|---|---|---|---|---|---|---|---|')
pairs = []
for f in sorted(glob.glob('after/*.json')):
    name = os.path.basename(f).split('--')[0]
    if not os.path.exists(f'before/{name}--dsafempc.json'):
        continue
    runs = {}
    for label, d in [(before_label, 'before'), (after_label, 'after')]:
        r = json.load(open(f'{d}/{name}--dsafempc.json'))
        t = r['trials']
        runs[label] = {(x['seed'], x['trial']): x for x in t}
        fails = {k: v for k, v in r['failures'].items() if k != 'none' and v}
        print(f"| {name} | {label} | {r['scgr']['mean']:.2f} | {r['collisions']} / {r['safety_violations']} | "
              f"{', '.join(f'{k} {v}' for k, v in fails.items()) or 'none'} | {min(x['min_clearance'] for x in t):.3f} | "
              f"{st.mean(x['min_clearance'] for x in t):.3f} | {sum(x['unsafe_plans'] for x in t)} | {sum(x['steps'] for x in t)} | "
              f"{r['time_per_action_ms']['median']:.1f} | {sum(x.get('deadline_plans', 0) for x in t)} |")
    b, a = runs[before_label], runs[after_label]
    diff = [a[k]['min_clearance'] - b[k]['min_clearance'] for k in sorted(b) if k in a]
    same = sum(a[k]['steps'] == b[k]['steps'] and a[k]['min_clearance'] == b[k]['min_clearance'] for k in b if k in a)
    se = st.stdev(diff) / len(diff) ** 0.5 if len(diff) > 1 else float('nan')
    pairs.append(f'{name} {st.mean(diff):+.4f} ± {se:.4f} m ({same} of {len(diff)} trials the same)')
print()
print('Paired per-trial smallest clearance, after - before: ' + '; '.join(pairs))
