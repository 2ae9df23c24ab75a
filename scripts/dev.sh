#!/usr/bin/env bash
# One entry point for a fresh machine: sets up .venv (idempotent, fast when nothing changed), then
#   bash scripts/dev.sh serve   # start the service (HTTP :8000 + Zenoh) with the shipped default model
#   bash scripts/dev.sh test    # run the whole test suite
#   bash scripts/dev.sh setup   # only set up
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.venv
PY=${PYTHON:-python3}

setup() {
  [ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
  # Re-install only when the dependency declarations change.
  stamp="$VENV/.deps-$(cat pyproject.toml clients/pyproject.toml | sha256sum | cut -c1-16)"
  if [ ! -f "$stamp" ]; then
    "$VENV/bin/python" -m pip install -q --upgrade pip
    # CPU build of torch (pinned: a plain `torch` would pull a multi-GB CUDA build).
    "$VENV/bin/python" -m pip install -q torch==2.13.0
    "$VENV/bin/python" -m pip install -q -e '.[dev]' -e './clients[zenoh,pcd,plot]'
    rm -f "$VENV"/.deps-*
    touch "$stamp"
  fi
}

cmd=${1:-}
shift || true
case "$cmd" in
  setup) setup ;;
  serve) setup; exec "$VENV/bin/python" -m service "$@" ;;
  test)  setup; exec "$VENV/bin/python" -m pytest "$@" ;;
  *) echo "usage: bash scripts/dev.sh {setup|serve|test} [args...]" >&2; exit 2 ;;
esac
