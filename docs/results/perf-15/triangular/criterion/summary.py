"""run.sh's criterion estimates (the middle of each `time: [lo mid hi]`),
before and after per round, and after / before pair by pair."""
import glob, os, re, statistics
os.chdir(os.path.dirname(os.path.abspath(__file__)))
unit = {'ns': 1e-3, 'µs': 1.0, 'us': 1.0, 'ms': 1e3, 's': 1e6}
def read(f):
    out, name = {}, None
    for line in open(f):
        line = line.strip()
        m = re.match(r'time:\s+\[\S+ \S+ (\S+) (\S+) \S+ \S+\]', line)
        if m and name:
            out[name] = float(m.group(1)) * unit[m.group(2)]
        elif line and not line.startswith('time:'):
            name = line.split()[0]
    return out
rounds = sorted({int(f.rsplit('-', 1)[1][:-4]) for f in glob.glob('*-before-*.txt')})
rows = {}
for kind in ['projection', 'planning']:
    for r in rounds:
        b, a = read(f'{kind}-before-{r}.txt'), read(f'{kind}-after-{r}.txt')
        for k in b:
            if k in a:
                rows.setdefault(k, []).append((b[k], a[k]))
print('| bench | before (µs, per round) | after | after / before, median of the rounds |')
print('|---|---|---|---|')
for k, v in rows.items():
    ratio = statistics.median(a / b for b, a in v)
    print(f"| {k} | {' / '.join(f'{b:.1f}' for b, _ in v)} | {' / '.join(f'{a:.1f}' for _, a in v)} | {ratio:.3f} ({sum(a < b for b, a in v)} of {len(v)} below 1) |")
