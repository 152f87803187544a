#!/bin/bash
# ROUNDS rounds, in turn: `petrel eval` of static's first trial with EVAL
# (a binary), then `petrel run` of the same trial (1 replica) for each of
# VARIANTS, space-separated NAME=BINARY[,VAR=VALUE...] (the variables set
# for that run; ROUTER=<endpoint> passes --router). Files into OUT:
# eval-<r>.json, run-<name>-<r>.{log,err} (the probes' lines in .err),
# rep-<name>-<r>/ (the run's report). Summaries: legs.py on the .err of a
# variant (cat them together), and the ratios from the reports.
cd "$(dirname "$0")/../../../../.."
export PATH=$HOME/.local/zenohd/bin:$PATH RAYON_NUM_THREADS=2
out=${OUT:?a folder}; mkdir -p $out
for r in $(seq 1 ${ROUNDS:-6}); do
  $EVAL eval -s scenarios/static.toml -p dsafempc --seeds 1 --trials 1 -q -o $out/eval-$r.json > /dev/null 2>&1
  for v in $VARIANTS; do
    name=${v%%=*}; rest=${v#*=}; bin=${rest%%,*}
    envs=$(echo "$rest" | cut -s -d, -f2- | tr , ' ')
    router=$(echo " $envs " | sed -n 's/.* ROUTER=\([^ ]*\) .*/--router \1/p')
    env $envs $bin run --scenario scenarios/static.toml --planner dsafempc --projectors 1 $router \
      --report $out/rep-$name-$r > $out/run-$name-$r.log 2> $out/run-$name-$r.err
  done
  echo "round $r done"
done
