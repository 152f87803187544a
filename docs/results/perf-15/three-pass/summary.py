"""Medians of run.sh's files: the services' ratio run / eval per round and
binary, where a remote call's time went, and the benches."""
import glob, json, os, re, statistics as st, sys
# The folder of run.sh's files: this one, or the argument.
os.chdir(sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__)))
rounds = sorted({int(f.rsplit('-', 1)[1].split('.')[0]) for f in glob.glob('services/run-*.log')})
med = st.median
def run_line(f):
    t = open(f).read()
    m = float(re.search(r'through the services: median ([0-9.]+) ms', t).group(1))
    r = re.search(r'shares a call, ([0-9.]+) KB of requests\): ([0-9.]+) ms to build and send the shares, ([0-9.]+) ms from then until the replies were taken \(the replicas ran ([0-9.]+) ms, summed; ([0-9.]+) ms on the way', t)
    if r:
        return m, float(r.group(1)), float(r.group(2)), float(r.group(4)), float(r.group(5))
    r = re.search(r'([0-9.]+) ms to build and send the shares, ([0-9.]+) ms from then until the replies were taken \(the replicas ran ([0-9.]+) ms, summed; ([0-9.]+) ms on the way', t)
    return m, float('nan'), float(r.group(1)), float(r.group(3)), float(r.group(4))
print('services (static, 1 replica): round | binary | eval median | run median | ratio | KB a call | send | replica | on the way (ms, per call)')
ratios = {'before': [], 'after': []}
parts = {'before': [], 'after': []}
for r in rounds:
    for b in ['before', 'after']:
        e = json.load(open(f'services/eval-{b}-{r}.json'))['time_per_action_ms']['median']
        m, kb, send, rep, way = run_line(f'services/run-{b}-{r}.log')
        ratios[b].append(m / e)
        parts[b].append((send, rep, way, kb))
        print(f'| {r} | {b} | {e:.2f} | {m:.1f} | {m/e:.2f} | {kb:.1f} | {send:.2f} | {rep:.2f} | {way:.2f} |')
for b in ['before', 'after'] if rounds else []:
    p = parts[b]
    print(f'{b}: ratio median {med(ratios[b]):.2f} (range {min(ratios[b]):.2f}-{max(ratios[b]):.2f}, {sum(x <= 1.3 for x in ratios[b])} of {len(ratios[b])} at or under 1.3); send {med(x[0] for x in p):.2f} ms, on the way {med(x[2] for x in p):.2f} ms (medians)')
def load(f):
    d = json.load(open(f)); b = d['breakdown_ms']
    return d['time_per_action_ms']['median'], b['denoise'], b['guidance'], b['projection']
br = sorted({int(f.rsplit('-', 1)[1][:-5]) for f in glob.glob('bench/static-*.json')})
if br:
    print('bench static: round | binary | dsafempc (denoise / guidance / projection) | dpcc-r | ratio; deck-3d dsafempc')
rs = {'before': [], 'after': []}
for r in br:
    for b in ['before', 'after']:
        a = load(f'bench/static-dsafempc-{b}-{r}.json'); c = load(f'bench/static-dpcc-r-{b}-{r}.json')
        k = load(f'bench/deck-3d-dsafempc-{b}-{r}.json')
        rs[b].append((a, c, k))
        print(f'| {r} | {b} | {a[0]:.2f} ({a[1]:.2f} / {a[2]:.2f} / {a[3]:.2f}) | {c[0]:.2f} | {a[0]/c[0]:.2f} | {k[0]:.2f} ({k[1]:.2f} / {k[2]:.2f} / {k[3]:.2f}) |')
for b in ['before', 'after'] if br else []:
    x = rs[b]
    q = [a[0] / c[0] for a, c, _ in x]
    deck = [k[0] for _, _, k in x]
    print(f'{b}: dsafempc median {med(a[0] for a,_,_ in x):.2f}, dpcc-r {med(c[0] for _,c,_ in x):.2f}, ratio median {med(q):.2f} (range {min(q):.2f}-{max(q):.2f}); deck-3d median {med(deck):.2f} ({sum(d <= 15 for d in deck)} of {len(deck)} at or under 15), guidance {med(k[2] for _,_,k in x):.2f}')
