#!/usr/bin/env bash
# The container, built and run: build the image with podman, start it, wait for its HEALTHCHECK to say
# healthy, send a real KITTI scan over HTTP and check the answer, stop it with SIGTERM and check that it
# shut down gracefully, report the image size.
#   bash scripts/container-check.sh
# Everything is optional (environment):
#   TERRAIN_IMAGE         the tag built and run (terrain-extension:check)
#   TERRAIN_BASE          base image; default localhost/terrain-base:bookworm when podman has it
#                         (scripts/container-base.sh makes it), else the Dockerfile's python:3.11-slim
#   TERRAIN_TORCH_WHEELS  a folder holding the CPU torch wheel, mounted into the build; default the pip
#                         find-links folder that holds it (PIP_FIND_LINKS, `pip config list`), else none:
#                         the public CPU index
#   TERRAIN_CA_BUNDLE     CA bundle mounted read-only for pip in the build (a TLS-inspecting proxy); default
#                         PIP_CERT, else /etc/ssl/certs/ca-certificates.crt when present; "none" for none
#   TERRAIN_SCAN          the scan sent (../shared/data/semantic-kitti-mini/sequences/00/velodyne/000000.bin)
#   TERRAIN_NETWORK       host (default: the service binds 127.0.0.1 on free ports) or bridge (-p to 8000)
#   TERRAIN_NO_BUILD=1    run the image already tagged TERRAIN_IMAGE
#   TERRAIN_PODMAN_FLAGS  global podman flags; default "--runtime runc --cgroup-manager=cgroupfs" when runc
#                         is installed (containers inside containers), else none
#   TERRAIN_HEALTH_TIMEOUT_S  how long to wait for healthy (180)
# Exit 0: every check passed, or podman is not installed ("skipped: ..."). Else 1, naming what failed.
set -euo pipefail
cd "$(dirname "$0")/.."

say() { echo "container-check: $*"; }
fail() { echo "container-check: FAIL: $*" >&2; exit 1; }

if ! command -v podman >/dev/null; then
  say "skipped: podman not installed (apt-get install -y podman runc)"
  exit 0
fi
command -v curl >/dev/null || fail "curl not installed: it sends the scan (apt-get install -y curl)"

image=${TERRAIN_IMAGE:-terrain-extension:check}
scan=${TERRAIN_SCAN:-../shared/data/semantic-kitti-mini/sequences/00/velodyne/000000.bin}
network=${TERRAIN_NETWORK:-host}
health_timeout_s=${TERRAIN_HEALTH_TIMEOUT_S:-180}
if [ -n "${TERRAIN_PODMAN_FLAGS+set}" ]; then
  read -r -a pflags <<<"$TERRAIN_PODMAN_FLAGS"
elif command -v runc >/dev/null; then
  pflags=(--runtime runc --cgroup-manager=cgroupfs)
else
  pflags=()
fi
pm() { podman "${pflags[@]}" "$@"; }

[ -f "$scan" ] || fail "scan $scan not found (set TERRAIN_SCAN to a KITTI .bin file)"
scan_bytes=$(stat -c %s "$scan")
[ "$scan_bytes" -gt 0 ] && [ $((scan_bytes % 16)) -eq 0 ] ||
  fail "scan $scan is $scan_bytes bytes; expected a non-empty KITTI .bin (a multiple of 16: x, y, z, remission float32)"
case "$network" in host | bridge) ;; *) fail "TERRAIN_NETWORK=$network; expected host or bridge" ;; esac

# ---- build
torch_pin=$(grep -o 'torch==[0-9][0-9.]*' Dockerfile | head -n 1)
[ -n "$torch_pin" ] || fail "Dockerfile names no torch==<version> pin"
torch_version=${torch_pin#torch==}

find_wheels() {  # the first pip find-links folder that holds the pinned CPU wheel for CPython 3.11
  local links="${PIP_FIND_LINKS:-}" py dir
  for py in python3 .venv/bin/python; do
    command -v "$py" >/dev/null 2>&1 || continue
    links+=" $("$py" -m pip config list 2>/dev/null | sed -n "s/^[^=]*find-links='\(.*\)'$/\1/p" | tr '\n' ' ')"
  done
  for dir in $links; do
    dir=${dir#file://}
    if [ -d "$dir" ] && compgen -G "$dir/torch-$torch_version+cpu-cp311-*.whl" >/dev/null; then
      echo "$dir"
      return
    fi
  done
}

if [ "${TERRAIN_NO_BUILD:-0}" = 1 ]; then
  pm image exists "$image" || fail "TERRAIN_NO_BUILD=1 but no image $image"
  built="not rebuilt"
else
  # --format docker: the OCI image format has no HEALTHCHECK; podman would drop it.
  args=(--format docker --network host --layers --file Dockerfile --tag "$image")
  base=${TERRAIN_BASE:-}
  if [ -z "$base" ] && pm image exists localhost/terrain-base:bookworm; then base=localhost/terrain-base:bookworm; fi
  if [ -n "$base" ]; then args+=(--build-arg "BASE=$base"); fi
  wheels=${TERRAIN_TORCH_WHEELS:-$(find_wheels)}
  if [ -n "$wheels" ]; then
    [ -d "$wheels" ] || fail "TERRAIN_TORCH_WHEELS=$wheels is not a folder"
    args+=(--volume "$(realpath "$wheels"):/wheels:ro" --build-arg TORCH_INDEX=/wheels)
  fi
  ca=${TERRAIN_CA_BUNDLE:-${PIP_CERT:-}}
  if [ -z "$ca" ] && [ -f /etc/ssl/certs/ca-certificates.crt ]; then ca=/etc/ssl/certs/ca-certificates.crt; fi
  if [ -n "$ca" ] && [ "$ca" != none ]; then
    [ -f "$ca" ] || fail "CA bundle $ca not found (TERRAIN_CA_BUNDLE=none for none)"
    args+=(--volume "$(realpath "$ca"):/run/pip-ca.crt:ro" --build-arg PIP_CA_BUNDLE=/run/pip-ca.crt)
  fi
  say "building $image (base ${base:-python:3.11-slim}, torch from ${wheels:-the public CPU index}, CA ${ca:-none})"
  t0=$(date +%s)
  pm build "${args[@]}" . || fail "podman build failed (output above)"
  build_s=$(($(date +%s) - t0))
  built="built in ${build_s} s"
  say "$built"
fi
size_mb=$(pm image inspect --format '{{.Size}}' "$image" | awk '{printf "%.0f", $1 / 1e6}')
say "image $image: ${size_mb} MB"

# ---- run
free_port() {
  if command -v python3 >/dev/null; then
    python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
  else
    echo $((20000 + RANDOM % 20000))
  fi
}
name=terrain-check-$$
tmp=$(mktemp -d)
trap 'pm rm --force --ignore "$name" >/dev/null 2>&1 || true; rm -rf "$tmp"' EXIT
port=$(free_port)
if [ "$network" = host ]; then
  zport=$(free_port)
  run_args=(--network host -e TERRAIN_HTTP_HOST=127.0.0.1 -e "TERRAIN_HTTP_PORT=$port"
    -e "TERRAIN_ZENOH_LISTEN=[\"tcp/127.0.0.1:$zport\"]")
else
  run_args=(--publish "127.0.0.1:$port:8000")
fi
# Without systemd podman cannot schedule the HEALTHCHECK (it says so on stderr): this script runs it below.
pm run --detach --name "$name" "${run_args[@]}" "$image" >/dev/null 2>"$tmp/run.err" ||
  { cat "$tmp/run.err" >&2; fail "podman run $image failed"; }
say "started $name (HTTP 127.0.0.1:$port, network $network)"

dump_logs() { echo "---- podman logs $name" >&2; pm logs "$name" >&2 || true; echo "----" >&2; }

# The HEALTHCHECK itself, run by podman (no systemd timer runs it here), until it passes.
t0=$(date +%s)
until pm healthcheck run "$name" >"$tmp/health" 2>&1; do
  if grep -q 'no defined healthcheck' "$tmp/health"; then fail "the image $image has no HEALTHCHECK"; fi
  state=$(pm inspect --format '{{.State.Status}}' "$name" 2>/dev/null || echo gone)
  if [ "$state" != running ]; then dump_logs; fail "the container is $state before it was healthy"; fi
  if [ $(($(date +%s) - t0)) -ge "$health_timeout_s" ]; then
    dump_logs
    fail "not healthy after $health_timeout_s s (HEALTHCHECK: GET /v2/health/ready)"
  fi
  sleep 2
done
health=$(pm inspect --format '{{.State.Health.Status}}' "$name" 2>/dev/null ||
  pm inspect --format '{{.State.Healthcheck.Status}}' "$name")
[ "$health" = healthy ] || { dump_logs; fail "health status is '$health' after a passing HEALTHCHECK; expected healthy"; }
healthy_s=$(($(date +%s) - t0))
say "healthy after ${healthy_s} s (podman inspect: $health)"

# ---- a real scan
url="http://127.0.0.1:$port/v1/models/pointr-terrain/predict"
code=$(curl -sS --max-time 60 --data-binary @"$scan" -H 'Content-Type: application/octet-stream' \
  -D "$tmp/headers" -o "$tmp/body" -w '%{http_code}' "$url") || { dump_logs; fail "POST $url: curl failed"; }
header() { sed -n "s/^$1: *//ip" "$tmp/headers" | tr -d '\r' | tail -n 1; }
[ "$code" = 200 ] || { cat "$tmp/body" >&2; echo >&2; dump_logs; fail "POST $url answered $code; expected 200"; }
version=$(header x-model-version)
points=$(header x-points)
body_bytes=$(stat -c %s "$tmp/body")
shipped=$(find model_store/pointr-terrain -mindepth 1 -maxdepth 1 -type d -regex '.*/[0-9]+' -printf '%f\n' | sort -n | tail -n 1)
[ -n "$version" ] || fail "the answer has no x-model-version header"
[ "$version" = "$shipped" ] || fail "x-model-version $version; expected $shipped, the newest version in model_store/pointr-terrain"
[ $((body_bytes % 16)) -eq 0 ] || fail "body is $body_bytes bytes; expected a multiple of 16 (rows of x, y, z, confidence float32)"
rows=$((body_bytes / 16))
[ "$rows" -gt 0 ] || fail "the answer has 0 rows; expected predicted road points for a real scan"
[ "$points" = "$rows" ] || fail "x-points says ${points:-nothing}; the body holds $rows rows"
say "scan $(basename "$scan") ($((scan_bytes / 16)) points) -> 200, $rows predicted rows, model version $version," \
  "$(header server-timing)"

# ---- SIGTERM
t0=$(date +%s)
pm stop --time 40 "$name" >/dev/null 2>"$tmp/stop.err" || { cat "$tmp/stop.err" >&2; fail "podman stop $name failed"; }
stop_s=$(($(date +%s) - t0))
exit_code=$(pm inspect --format '{{.State.ExitCode}}' "$name")
pm logs "$name" >"$tmp/log" 2>&1 || true
case "$exit_code" in 0 | 143) ;; *) cat "$tmp/log" >&2; fail "exit code $exit_code after SIGTERM; expected 0 or 143" ;; esac
grep -q 'service stopped' "$tmp/log" || { cat "$tmp/log" >&2; fail "the log does not show the graceful shutdown ('service stopped')"; }
if grep -q 'Traceback' "$tmp/log"; then cat "$tmp/log" >&2; fail "the log holds a traceback"; fi
say "SIGTERM: stopped in ${stop_s} s, exit code $exit_code, log: $(grep -E 'Shutting down|service stopped' "$tmp/log" | sed 's/.*: *//' | paste -sd ';' | sed 's/;/; /g')"

say "PASS: image $image ${size_mb} MB, $built, healthy after ${healthy_s} s, a real scan answered, stopped cleanly"
