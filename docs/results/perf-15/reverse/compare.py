"""The 10 x 4 outcomes of this folder's runs, one line per file: SCGR,
collisions, violations, failures, the smallest clearance and the mean of
the trials' smallest, steps, unsafe plans, median ms, deadline plans."""
import glob, json, sys

for f in sorted(glob.glob(sys.argv[1] + "/*.json")):
    d = json.load(open(f))
    tr = d["trials"]
    mins = [t["min_clearance"] for t in tr]
    fails = [k for k, n in d["failures"].items() if n and k != "none"]
    print(
        f"{f.split('/')[-1]:42s} scgr {d['scgr']['mean']:.2f} coll {d['collisions']} viol {d['safety_violations']} "
        f"fail {fails} min {min(mins):.3f} mean-min {sum(mins)/len(mins):.3f} steps {sum(t['steps'] for t in tr)} "
        f"unsafe {sum(t['unsafe_plans'] for t in tr)} med {d['time_per_action_ms']['median']:.1f} "
        f"dl {sum((t.get('deadline_plans') or 0) for t in tr)}"
    )
