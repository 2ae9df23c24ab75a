#!/usr/bin/env bash
# The peer servers' own virtual environment (.venv-peers, gitignored), pinned, apart from the project's:
# TorchServe and LitServe bring their own fastapi/uvicorn versions, and the service never imports them.
#   bash bench/peers/setup.sh     # then: .venv/bin/python bench/peers/run.py
# TorchServe's frontend needs Java 17 (`java -version`); torch is the same CPU build as the project's.
set -euo pipefail
cd "$(dirname "$0")/../.."
command -v java >/dev/null || { echo "TorchServe needs a Java 17 runtime (apt-get install openjdk-17-jre-headless)" >&2; exit 1; }
[ -x .venv-peers/bin/python ] || python3.11 -m venv .venv-peers 2>/dev/null || python3 -m venv .venv-peers
.venv-peers/bin/pip install -q torch==2.13.0 numpy fpsample httpx \
  torchserve==0.12.0 torch-model-archiver==0.12.0 litserve==0.2.19
.venv-peers/bin/python -c "import torch, ts, litserve; print('peers ready: torch', torch.__version__, 'litserve', litserve.__version__)"
