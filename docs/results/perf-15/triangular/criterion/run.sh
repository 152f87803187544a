#!/bin/bash
# The structured projector's criterion benches (crates/petrel-core/benches/
# projection.rs, structured only) and plan/*_static_2_threads
# (benches/planning.rs), the bench binaries built before the change
# (BEFORE_DIR) and with it (AFTER_DIR) in turn, ROUNDS (4) rounds.
cd "$(dirname "$0")/../../../../.."
out=docs/results/perf-15/triangular/criterion
export RAYON_NUM_THREADS=2
for r in $(seq 1 ${ROUNDS:-4}); do
  for b in before after; do
    dir=$BEFORE_DIR; [ $b = after ] && dir=$AFTER_DIR
    $dir/projection --bench 'structured' --warm-up-time 1 --measurement-time 3 --noplot 2>/dev/null | grep -E "^projection|time:" > $out/projection-$b-$r.txt
    $dir/planning --bench 'static_2_threads' --warm-up-time 1 --measurement-time 4 --noplot 2>/dev/null | grep -E "^plan|time:" > $out/planning-$b-$r.txt
  done
done
