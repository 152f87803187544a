#!/usr/bin/env python3
"""Medians over the rounds of the sampler's remote reverse-process line in
each variant's petrel run log (run-<name>-<r>.log): ms to build and send the
share, until its reply was taken, the replica's own time, on the way.
Usage: breakdown.py FOLDER..."""
import os, re, statistics, sys
pat = re.compile(r"([\d.]+) ms to build and send the shares, ([\d.]+) ms from then until the replies were taken \(the replicas ran ([\d.]+) ms, summed; ([\d.]+) ms on the way")
rows = {}
for folder in sys.argv[1:]:
    for f in os.listdir(folder):
        m = re.match(r"run-([A-Za-z0-9]+)-\d+\.log$", f)
        if not m:
            continue
        g = pat.search(open(os.path.join(folder, f)).read())
        if g:
            rows.setdefault(m.group(1), []).append([float(x) for x in g.groups()])
print("variant: build+send | until the reply | replica ran | on the way (medians, ms; rounds)")
for n in sorted(rows):
    cols = list(zip(*rows[n]))
    print(f"{n}: " + " | ".join(f"{statistics.median(c):.2f}" for c in cols) + f"  ({len(rows[n])})")
