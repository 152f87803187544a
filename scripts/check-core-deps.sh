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
