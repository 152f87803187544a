#!/usr/bin/env python3
"""Per round: petrel eval's median time per action, and each variant's
petrel run median with its ratio to that round's eval; then the medians of
the ratios and each variant's ratio to A pair by pair (round by round).
Usage: summary.py FOLDER (eval-<r>.json, rep-<name>-<r>.json or
rep-<name>-<r>/result.json, as callbacks/probes/run.sh leaves them)."""
import json, os, re, statistics, sys

folder = sys.argv[1]
def median_of(path):
    return json.load(open(path))["time_per_action_ms"]["median"]

rounds = sorted({int(m.group(1)) for f in os.listdir(folder) if (m := re.match(r"eval-(\d+)\.json$", f))})
names = sorted({m.group(1) for f in os.listdir(folder) if (m := re.match(r"rep-([A-Za-z0-9]+)-\d+", f))})
ratios = {n: [] for n in names}
runs = {n: [] for n in names}
for r in rounds:
    e = median_of(os.path.join(folder, f"eval-{r}.json"))
    line = [f"round {r}: eval {e:.2f}"]
    for n in names:
        p = os.path.join(folder, f"rep-{n}-{r}.json")
        if not os.path.exists(p):
            p = os.path.join(folder, f"rep-{n}-{r}", "result.json")
        v = median_of(p)
        runs[n].append(v)
        ratios[n].append(v / e)
        line.append(f"{n} {v:.2f} ({v / e:.2f})")
    print(" | ".join(line))
print("median of the ratios to eval: " + ", ".join(f"{n} {statistics.median(ratios[n]):.3f}" for n in names))
print("range of the ratios: " + ", ".join(f"{n} {min(ratios[n]):.2f}-{max(ratios[n]):.2f}" for n in names))
if "A" in runs:
    for n in names:
        if n != "A":
            pairs = [b / a for a, b in zip(runs["A"], runs[n])]
            print(f"{n} / A pair by pair: median {statistics.median(pairs):.3f} (" + ", ".join(f"{x:.2f}" for x in pairs) + ")")
