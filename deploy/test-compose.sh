#!/usr/bin/env bash
# Builds the image and flies a mission with one container per service (3
# projection replicas, the associating tracker) through the router
# container; fails unless the simulator reports the goal reached safely.
set -euo pipefail
cd "$(dirname "$0")"
scenario="${SCENARIO:-dynamic-1}"
./build-image.sh
out=$(mktemp -d)
project="petrel-ci-$$"
cleanup() { docker-compose -p "$project" down --remove-orphans -t 5 >/dev/null 2>&1 || true; rm -rf "$out"; }
trap cleanup EXIT
export SCENARIO="$scenario"
# The report goes to ./out (the compose file's volume) of a copy in $out.
cp docker-compose.yml "$out/"
mkdir -p "$out/out"
timeout 600 docker-compose -p "$project" -f "$out/docker-compose.yml" up --abort-on-container-exit --exit-code-from sim \
  2>&1 | grep -E 'sim_1|ERROR|error' || true
status=$(docker inspect -f '{{.State.ExitCode}}' "${project}_sim_1" 2>/dev/null || echo missing)
result="$out/out/$scenario/result.json"
if [ "$status" != "0" ] || ! [ -f "$result" ]; then
  echo "the mission in containers failed (simulator exit $status)" >&2
  exit 1
fi
python3 - "$result" <<'PY'
import json, sys
t = json.load(open(sys.argv[1]))["trials"][0]
assert t["goal_reached"] and not t["collision"], t
print(f"containers: goal reached in {t['steps']} steps, min clearance {t['min_clearance']:.3f} m")
PY
