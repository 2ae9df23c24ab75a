#!/usr/bin/env bash
# A local Python 3.11 base image made from this machine's own Debian package sources, for hosts where
# Docker Hub (python:3.11-slim) cannot be reached. The Dockerfile takes it as `--build-arg BASE=...`.
#   bash scripts/container-base.sh                       # -> localhost/terrain-base:bookworm
#   bash scripts/container-base.sh localhost/my-base:1   # another name
# python3-venv is all the build needs (the venv brings its own pip): no python3-pip, no compilers. As in
# Debian's slim images, dpkg leaves out documentation, man pages and translations (the copyright files stay).
# Set TERRAIN_BASE_PACKAGES to change the package list.
set -euo pipefail
image=${1:-localhost/terrain-base:bookworm}
packages=${TERRAIN_BASE_PACKAGES:-python3,python3-venv}
suite=${TERRAIN_BASE_SUITE:-bookworm}  # Debian 12: Python 3.11, the version the project targets

for tool in mmdebstrap podman; do
  command -v "$tool" >/dev/null || { echo "container-base: $tool not installed (apt-get install -y $tool)" >&2; exit 1; }
done
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
mmdebstrap --variant=minbase --include="$packages" \
  --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-include=/usr/share/doc/*/copyright' \
  --dpkgopt='path-exclude=/usr/share/man/*' --dpkgopt='path-exclude=/usr/share/info/*' \
  --dpkgopt='path-exclude=/usr/share/locale/*' \
  "$suite" "$tmp/base.tar"
podman import --change 'CMD ["python3"]' "$tmp/base.tar" "$image" >/dev/null
podman run --rm --network host "$image" python3 -c 'import sys, venv; print("container-base:", sys.version.split()[0])'
echo "container-base: $image ($(podman image inspect --format '{{.Size}}' "$image" | awk '{printf "%.0f MB", $1 / 1e6}'))"
