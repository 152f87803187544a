"""Medians of run.sh's files: per round, before and after, and the ratios
(of this folder, or of the folder given, e.g. ../../help/bench)."""
import json, statistics, glob, os, sys
os.chdir(sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__)))
def load(f):
    d = json.load(open(f)); b = d['breakdown_ms']
    return d['time_per_action_ms']['median'], b['denoise'], b['guidance'], b['projection']
rounds = sorted({int(f.rsplit('-', 1)[1][:-5]) for f in glob.glob('static-*.json')})
if rounds:
    print('static: round | binary | dsafempc (denoise / guidance / projection) | dpcc-r | ratio')
ratios = {'before': [], 'after': []}
for r in rounds:
    for b in ['before', 'after']:
        a, c = load(f'static-dsafempc-{b}-{r}.json'), load(f'static-dpcc-r-{b}-{r}.json')
        ratios[b].append(a[0] / c[0])
        print(f'| {r} | {b} | {a[0]:.2f} ({a[1]:.2f} / {a[2]:.2f} / {a[3]:.2f}) | {c[0]:.2f} ({c[1]:.2f} / {c[2]:.2f} / {c[3]:.2f}) | {a[0]/c[0]:.2f} |')
for b in ['before', 'after'] if rounds else []:
    ds = [load(f'static-dsafempc-{b}-{r}.json') for r in rounds]
    dp = [load(f'static-dpcc-r-{b}-{r}.json') for r in rounds]
    med = lambda xs, i: statistics.median(x[i] for x in xs)
    print(f'{b}: dsafempc median {med(ds,0):.2f} (guidance {med(ds,2):.2f}), dpcc-r {med(dp,0):.2f}, ratio median {statistics.median(ratios[b]):.2f} (range {min(ratios[b]):.2f}-{max(ratios[b]):.2f})')
# The denoiser's stage is the same code in both planners: the time over
# it reads each run against the machine's speed of that moment.
norm = {b: [] for b in ['before', 'after']}
for b in ['before', 'after'] if rounds else []:
    for r in rounds:
        a, c = load(f'static-dsafempc-{b}-{r}.json'), load(f'static-dpcc-r-{b}-{r}.json')
        norm[b].append((a[0] / a[1]) / (c[0] / c[1]))
    print(f'{b}: ratio of the times over their denoiser stage, median {statistics.median(norm[b]):.2f} (range {min(norm[b]):.2f}-{max(norm[b]):.2f})')
dr = sorted({int(f.rsplit('-', 1)[1][:-5]) for f in glob.glob('deck-3d-*.json')})
if dr:
    print('deck-3d: round | before | after | after/before')
for r in dr:
    a, b = load(f'deck-3d-before-{r}.json'), load(f'deck-3d-after-{r}.json')
    print(f'| {r} | {a[0]:.2f} ({a[1]:.2f} / {a[2]:.2f} / {a[3]:.2f}) | {b[0]:.2f} ({b[1]:.2f} / {b[2]:.2f} / {b[3]:.2f}) | {b[0]/a[0]:.2f} |')
for b in ['before', 'after'] if dr else []:
    xs = [load(f'deck-3d-{b}-{r}.json') for r in dr]
    print(f'deck-3d {b}: median {statistics.median(x[0] for x in xs):.2f}, guidance {statistics.median(x[2] for x in xs):.2f}')
