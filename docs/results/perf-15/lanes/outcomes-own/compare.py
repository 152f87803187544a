import json,os,sys
def row(d):
    tr=d['trials']; mins=[t['min_clearance'] for t in tr]
    f=','.join(f"{k} {v}" for k,v in d['failures'].items() if v and k!='none') or 'none'
    return f"{d['scgr']['mean']:.2f} | {d['collisions']} / {d['safety_violations']} | {f} | {min(mins):.3f} | {sum(mins)/len(mins):.3f} | {sum(t.get('unsafe_plans',0) for t in tr)} | {sum(t['steps'] for t in tr)} | {d['time_per_action_ms']['median']:.1f}"
for s in ['deck-3d','jacket-2d','jacket-rotor-3d','rotor-gate-2d','swarm-2d','tower-3d','pocket-2d','pocket-3d','wall-2d']:
    new=f'/tmp/own104/own-{s}--dsafempc.json'
    if not os.path.exists(new): continue
    old=f'docs/results/perf-15/feasible-stop/on/{s}--dsafempc-fs.json'
    src='2026-12-20 feasible-stop'
    if not os.path.exists(old): old=f'docs/results/perf-15/backup/own/{s}--dsafempc.json'; src='backup'
    print(f"| {s} | {src} | {row(json.load(open(old)))} |")
    print(f"| {s} | now | {row(json.load(open(new)))} |")
