"""Whether run.sh's flights (in this folder, or the one given) are the
same as main's before the change
(perf-15/noise-draw/identical/<scenario>-after.json, or <scenario>.json in
the second folder given: run.sh's output of another binary): every
trial's fields but its times."""
import glob, json, os, sys
here = os.path.dirname(os.path.abspath(__file__))
ref = sys.argv[2] if len(sys.argv) > 2 else None
main = os.path.abspath(ref) if ref else os.path.join(here, '../../noise-draw/identical')
suffix = '' if ref else '-after'
os.chdir(sys.argv[1] if len(sys.argv) > 1 else here)
strip = lambda t: {k: v for k, v in t.items() if 'ms' not in k and 'time_per' not in k}
for f in sorted(glob.glob('*.json')):
    n = f[:-len('.json')]
    a = json.load(open(f'{main}/{n}{suffix}.json'))['trials']
    b = json.load(open(f))['trials']
    same = [strip(x) for x in a] == [strip(y) for y in b]
    print(f'{n}: {"the same" if same else "DIFFERENT"} in {len(a)} trials; steps and smallest clearance (m):',
          [(t['steps'], round(t['min_clearance'], 4)) for t in b])
