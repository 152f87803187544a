#!/usr/bin/env bash
# Builds the image `petrel:latest` with no registry: the project's release
# binaries, the shared libraries they link (from this machine), the shipped
# models and the scenarios, imported as a root file system (`docker import`).
# The edge binary is built on its own (`-p petrel-edge`: the core without its
# `diffusion` feature), so it links neither the model nor candle.
#
# PETREL_IMAGE_EDGE=workspace puts the workspace build's petrel-edge in the
# image instead (the same code, with candle linked and unused). CI does this
# to skip a second release build of zenoh and its dependencies (about 15
# minutes on 2 cores: the edge alone resolves other features for ~20 shared
# crates, so nothing of the workspace build is reused); it checks the core
# without `diffusion` (`cargo check -p petrel-core --no-default-features`)
# and the edge's dependency rule (scripts/check-core-deps.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
tag="${1:-petrel:latest}"
case "${PETREL_IMAGE_EDGE:-alone}" in
  alone)
    cargo build --release -p petrel-edge --bins
    cp target/release/petrel-edge target/petrel-edge-nocandle
    cargo build --release --workspace --bins
    edge=target/petrel-edge-nocandle
    ;;
  workspace)
    cargo build --release --workspace --bins
    edge=target/release/petrel-edge
    ;;
  *)
    echo "PETREL_IMAGE_EDGE must be alone (the default) or workspace, not '${PETREL_IMAGE_EDGE}'" >&2
    exit 2
    ;;
esac
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
mkdir -p "$root/usr/local/bin" "$root/petrel" "$root/tmp" "$root/out"
chmod 1777 "$root/tmp"
bins=(petrel-router petrel-relay petrel-tracker petrel-projector petrel-sim petrel-ctl petrel-sampler petrel-vehicle-sim petrel)
for b in "${bins[@]}"; do cp "target/release/$b" "$root/usr/local/bin/"; done
cp "$edge" "$root/usr/local/bin/petrel-edge"
strip --strip-debug "$root"/usr/local/bin/*
for b in "$root"/usr/local/bin/*; do
  for lib in $(ldd "$b" | grep -o '/[^ ]*'); do
    mkdir -p "$root$(dirname "$lib")"
    cp -L "$lib" "$root$lib"
  done
done
cp -r assets scenarios "$root/petrel/"
mkdir -p "$root/petrel/deploy"
cp deploy/router.json5 deploy/credentials.txt "$root/petrel/deploy/"
tar -C "$root" -c . | docker import \
  --change 'WORKDIR /petrel' \
  --change 'ENV PATH=/usr/local/bin' \
  --change 'ENV RUST_LOG=info,zenoh=warn' \
  - "$tag" >/dev/null
echo "built $tag ($(du -sh "$root" | cut -f1))"
