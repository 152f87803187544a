#!/bin/bash
# dsafempc at 10 x 4 with the structured least-violation QP (d0edd0a, where
# it was the default), one projection thread, two evaluations at a time: the
# five public scenarios, then the project's own (and petrel on tower-3d;
# wall-2d was stopped unfinished). BIN: the binary (default
# target/release/petrel). With a binary after d0edd0a, use CFG=planners.toml
# of this folder (the setting is no longer the default).
cd "$(dirname "$0")/../../../.."
BIN=${BIN:-target/release/petrel}
export RAYON_NUM_THREADS=1
cfg=${CFG:-docs/results/perf-15/feasible-stop/planners.toml}
out=docs/results/perf-15/least-violation
pub() { $BIN eval -s scenarios/$1.toml -p dsafempc --seeds 10 --trials 4 --config $cfg -q -o $out/outcomes-10x4/$1--dsafempc.json > $out/outcomes-10x4/$1.log 2>&1; }
own() { $BIN eval -s scenarios/own/$1.toml -p ${2:-dsafempc} --seeds 10 --trials 4 --config $cfg -q -o $out/outcomes-own/own-$1--${2:-dsafempc}.json > $out/outcomes-own/$1-${2:-dsafempc}.log 2>&1; }
(pub static; pub dynamic-2; pub turbine-3d; own tower-3d; own jacket-2d; own pocket-2d; own wall-2d) &
(pub dynamic-1; pub dynamic-3; own deck-3d; own jacket-rotor-3d; own rotor-gate-2d; own swarm-2d; own tower-3d petrel; own pocket-3d) &
wait
echo done > $out/DONE
