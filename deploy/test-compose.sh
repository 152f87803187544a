#!/usr/bin/env bash
# Builds the image and flies a mission with one container per service (3
# projection replicas, the associating tracker) through the router
# container, then the same mission flown by the MAVLink vehicle stand-in in a
# container of its own (docker-compose.vehicle.yml), then over TLS with
# mutual authentication (docker-compose.tls.yml, certificates made here);
# fails unless the simulator reports the goal reached safely each time.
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
cp docker-compose.yml docker-compose.vehicle.yml docker-compose.tls.yml "$out/"
# TLS: a CA and a certificate per role, made here (never committed).
../target/release/petrel-ctl certs --out "$out/certs" --hosts router,localhost,127.0.0.1 >/dev/null

fly() {
  local label="$1"; shift
  local files=()
  for f in "$@"; do files+=(-f "$out/$f"); done
  rm -rf "$out/out"; mkdir -p "$out/out"
  # Detached, waiting for the simulator: the services restart on failure
  # (the compose file), so one that dies is started again and the mission
  # goes on, as deployed; `up --exit-code-from sim` would end it all.
  docker-compose -p "$project" "${files[@]}" up -d >/dev/null 2>&1
  timeout 600 docker wait "${project}_sim_1" >/dev/null 2>&1 || true
  docker-compose -p "$project" "${files[@]}" logs --no-color 2>&1 | grep -E 'sim_1|vehicle_1|ERROR|error' || true
  # Say which service died on the way, and how.
  local c
  for c in $(docker-compose -p "$project" "${files[@]}" ps -q 2>/dev/null); do
    read -r restarts name < <(docker inspect -f '{{.RestartCount}} {{.Name}}' "$c")
    if [ "${restarts:-0}" != "0" ]; then
      echo "${name#/} died and was started again ${restarts} time(s); its log before:" >&2
      docker logs --tail 30 "$c" 2>&1 | sed 's/^/    /' >&2 || true
    fi
  done
  local status
  status=$(docker inspect -f '{{.State.Status}}:{{.State.ExitCode}}' "${project}_sim_1" 2>/dev/null || echo missing)
  status="${status/exited:/}"
  local result="$out/out/$scenario/result.json"
  if [ "$status" != "0" ] || ! [ -f "$result" ]; then
    docker-compose -p "$project" "${files[@]}" logs --no-color --tail 40 sim router edge sampler >&2 || true
    echo "the mission in containers ($label) failed (simulator exit $status)" >&2
    exit 1
  fi
  python3 - "$result" "$label" <<'PY'
import json, sys
t = json.load(open(sys.argv[1]))["trials"][0]
assert t["goal_reached"] and not t["collision"], t
print(f"containers ({sys.argv[2]}): goal reached in {t['steps']} steps, min clearance {t['min_clearance']:.3f} m")
PY
  # Each planning call's candidates went to the replicas (their reverse
  # process runs there): a share the sampler had to run itself is logged. A
  # path that fails every time (a replica without the models, the access
  # control refusing the key) falls back at least once a second per replica
  # (some 30 times a flight); a few at the start (links still opening) pass.
  local fallbacks
  fallbacks=$(docker-compose -p "$project" "${files[@]}" logs --no-color sampler 2>&1 | grep -c 'candidates here' || true)
  echo "containers ($label): ${fallbacks} shares the sampler ran itself"
  if [ "${fallbacks:-0}" -ge 10 ]; then
    docker-compose -p "$project" "${files[@]}" logs --no-color --tail 40 sampler projector >&2 || true
    echo "the replicas did not take the planning calls ($label)" >&2
    exit 1
  fi
  docker-compose -p "$project" "${files[@]}" down --remove-orphans -t 5 >/dev/null 2>&1 || true
}

fly "simulated drone" docker-compose.yml
fly "MAVLink vehicle stand-in" docker-compose.yml docker-compose.vehicle.yml
fly "TLS with mutual authentication" docker-compose.yml docker-compose.tls.yml
