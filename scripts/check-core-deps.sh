#!/usr/bin/env bash
# The core crate must not depend on networking: no tokio, zenoh or prost in
# its normal dependency tree (STYLE.md, "The algorithm knows nothing about the network").
set -euo pipefail
cd "$(dirname "$0")/.."
tree=$(cargo tree -p petrel-core -e normal --prefix none --offline 2>/dev/null || cargo tree -p petrel-core -e normal --prefix none)
bad=$(echo "$tree" | grep -E '^(tokio|zenoh|prost|async-std|mio)[ -]' || true)
if [ -n "$bad" ]; then
  echo "petrel-core depends on networking crates:" >&2
  echo "$bad" | sort -u >&2
  exit 1
fi
echo "petrel-core: no networking dependencies ($(echo "$tree" | sort -u | wc -l) crates checked)"

# The edge binary runs on the drone: its crate (and the shared service crate
# it links) must link neither the model's candle nor gemm.
for crate in petrel-edge petrel-service; do
  tree=$(cargo tree -p "$crate" -e normal --prefix none --offline 2>/dev/null || cargo tree -p "$crate" -e normal --prefix none)
  bad=$(echo "$tree" | grep -E '^(candle-core|candle-nn|gemm|safetensors)[ -]' || true)
  if [ -n "$bad" ]; then
    echo "$crate (linked by the drone's petrel-edge) depends on the model's crates:" >&2
    echo "$bad" | sort -u >&2
    exit 1
  fi
  echo "$crate: no candle ($(echo "$tree" | sort -u | wc -l) crates checked)"
done
