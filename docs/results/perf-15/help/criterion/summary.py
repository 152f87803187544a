"""The criterion runs of plan-static-2-threads.txt: each planner's estimate
before and after, round by round, and the ratio pair by pair."""
import os, re, statistics
os.chdir(os.path.dirname(os.path.abspath(__file__)))
txt = open('plan-static-2-threads.txt').read()
blocks = re.findall(r'== round (\d+) (\w+)\n(.*?)(?=== round|\Z)', txt, re.S)
t = {}
for r, b, body in blocks:
    for name, mid in re.findall(r'plan/(\S+)_static_2_threads\s+time:\s+\[\S+ \S+ (\S+) ms', body):
        t[(name, b, int(r))] = float(mid)
for name in ['dsafempc', 'dpcc-r']:
    rs = sorted({r for (n, b, r) in t if n == name})
    row = lambda b: ' / '.join('%.2f' % t[(name, b, r)] for r in rs)
    q = [t[(name, 'after', r)] / t[(name, 'before', r)] for r in rs]
    print(f'{name}: before {row("before")} ms; after {row("after")} ms; '
          f'after/before median {statistics.median(q):.3f} ({sum(x < 1 for x in q)} of {len(q)} below 1)')
