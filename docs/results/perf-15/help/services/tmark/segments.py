import sys, statistics
seq = ['put petrel/d1/state/raw','relay_in','put petrel/d1/state','samp_state_in','put petrel/d1/obstacles/detections','tracker_in','put petrel/d1/obstacles','samp_fc_in','plan_start','plan_put','edge_plan_in','put petrel/d1/cmd','sim_cmd_in']
res = {}
for f in sys.argv[1:]:
    ev = []
    for l in open(f):
        if l.startswith('TMARK'):
            p = l.split(' ', 2); ev.append((int(p[1]), p[2].strip()))
    ev.sort()
    cycles = []; cur = None
    for t, w in ev:
        if w == seq[0]:
            cur = {w: t}; cycles.append(cur)
        elif cur is not None and w in seq and w not in cur:
            cur[w] = t
    d = {}
    for c in cycles[5:]:
        if all(k in c for k in seq):
            for a, b in [(0,1),(1,2),(2,3),(4,5),(5,6),(6,7),(3,8),(7,8),(8,9),(9,10),(10,11),(11,12),(0,12)]:
                d.setdefault(f'{seq[a]} -> {seq[b]}', []).append(c[seq[b]] - c[seq[a]])
    res[f] = {k: statistics.median(v) for k, v in d.items()}
keys = list(next(iter(res.values())).keys())
print('segment (median us) | ' + ' | '.join(f.split('/')[-1] for f in res))
for k in keys:
    print(f'{k:60s} ' + ' '.join(f'{res[f].get(k, 0):8.0f}' for f in res))
