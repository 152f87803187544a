"""run.sh's rounds: each run's median ms per action over the eval's."""
import json, glob, os, re, statistics
os.chdir(os.path.dirname(os.path.abspath(__file__)))
rounds = sorted(int(f[5:-5]) for f in glob.glob('eval-*.json'))
kinds = ['before', 'after', 'after-via-router']
ratios = {k: [] for k in kinds}
print('round | eval | ' + ' | '.join(f'{k} (ratio)' for k in kinds))
for r in rounds:
    e = json.load(open(f'eval-{r}.json'))['time_per_action_ms']['median']
    row = [f'{r}', f'{e:.2f}']
    for k in kinds:
        try:
            m = float(re.search(r'median ([0-9.]+) ms', open(f'run-{k}-{r}.log').read()).group(1))
        except (FileNotFoundError, AttributeError):
            row.append('-'); continue
        ratios[k].append(m / e)
        row.append(f'{m:.1f} ({m / e:.2f})')
    print('| ' + ' | '.join(row) + ' |')
for k in kinds:
    x = ratios[k]
    if x:
        print(f'{k}: ratio median {statistics.median(x):.2f} (range {min(x):.2f}-{max(x):.2f}), {sum(v <= 1.3 for v in x)} of {len(x)} rounds <= 1.3x')
