import re, collections, sys
f, names = sys.argv[1], sys.argv[2:]
iv = collections.defaultdict(list)
for l in open(f):
    p = l.split()
    if len(p) < 6 or not re.match(r'^\d+\.\d+$', p[0]): continue
    t = float(p[0]); task = p[2]
    try: run = float(p[-1]) / 1e3
    except: continue
    iv[task].append((t - run, t))
workers = [k for k in iv if any(k.startswith(n) for n in names)]
W = sorted(x for k in workers for x in iv[k])
calls = []
for a, b in W:
    if calls and a - calls[-1][1] < 0.0003: calls[-1][1] = max(calls[-1][1], b)
    else: calls.append([a, b])
calls = [c for c in calls if 0.002 < c[1] - c[0] < 0.05]
L = sorted(c[1]-c[0] for c in calls)
print(len(calls), 'windows, median', round(L[len(L)//2]*1e3, 2), 'ms')
def overlap(ints):
    tot = 0
    for a, b in ints:
        for c in calls:
            lo, hi = max(a, c[0]), min(b, c[1])
            if hi > lo: tot += hi - lo
    return tot
n = len(calls)
for k in sorted(iv, key=lambda k: -overlap(iv[k]))[:6]:
    print(f'{k:40s} inside the windows {overlap(iv[k])*1e3/n:6.3f} ms a window')
