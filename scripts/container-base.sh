#!/usr/bin/env bash
# A local Python 3.11 base image made from this machine's own Debian package sources, for hosts where
# Docker Hub (python:3.11-slim) cannot be reached. The Dockerfile takes it as `--build-arg BASE=...`.
#   bash scripts/container-base.sh                       # -> localhost/terrain-base:bookworm
#   bash scripts/container-base.sh localhost/my-base:1   # another name
# python3-venv is all the build needs (the venv brings its own pip): no python3-pip, no compilers, no
# Recommends. ca-certificates: Debian's pip trusts the system store. usrmerge, which the essential set
# brings along with perl (~55 MB), goes again: usr-is-merged says the same to apt. As in Debian's slim images, dpkg leaves out documentation, man pages and
# translations (the copyright files stay). TERRAIN_BASE_PACKAGES changes the package list.
set -euo pipefail
image=${1:-localhost/terrain-base:bookworm}
packages=${TERRAIN_BASE_PACKAGES:-python3,python3-venv,ca-certificates,usr-is-merged}
suite=${TERRAIN_BASE_SUITE:-bookworm}  # Debian 12: Python 3.11, the version the project targets

for tool in mmdebstrap podman; do
  command -v "$tool" >/dev/null || { echo "container-base: $tool not installed (apt-get install -y $tool)" >&2; exit 1; }
done
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# shellcheck disable=SC2016  # "$1" in the hook is mmdebstrap's: the root being built
mmdebstrap --variant=minbase --include="$packages" --aptopt='APT::Install-Recommends "false"' \
  --dpkgopt='path-exclude=/usr/share/doc/*' --dpkgopt='path-include=/usr/share/doc/*/copyright' \
  --dpkgopt='path-exclude=/usr/share/man/*' --dpkgopt='path-exclude=/usr/share/info/*' \
  --dpkgopt='path-exclude=/usr/share/locale/*' \
  --customize-hook='chroot "$1" dpkg --purge usrmerge libfile-find-rule-perl libnumber-compare-perl libtext-glob-perl perl libperl5.36 perl-modules-5.36' \
  "$suite" "$tmp/base.tar"
podman import --change 'CMD ["python3"]' "$tmp/base.tar" "$image" >/dev/null
podman run --rm --network host "$image" python3 -c 'import sys, venv; print("container-base:", sys.version.split()[0])'
echo "container-base: $image ($(podman image inspect --format '{{.Size}}' "$image" | awk '{printf "%.0f MB", $1 / 1e6}'))"
