# Terrain extension service: HTTP :8000 + Zenoh :7447, CPU-only torch, the shipped model store in /models.
#   docker build -t terrain-extension .
#   docker run --rm -p 8000:8000 -p 7447:7447 terrain-extension
#   docker run --rm -p 8000:8000 -v "$PWD/model_store:/models:ro" terrain-extension   # your own store
#   docker run --rm -p 8000:8000 -p 7447:7447 -v "$PWD/zenoh-users.txt:/run/zenoh-users.txt:ro" \
#     -e TERRAIN_ZENOH_DICTIONARY_FILE=/run/zenoh-users.txt terrain-extension   # Zenoh user/password required
# Build arguments (all optional; scripts/container-check.sh uses them where Docker Hub is out of reach):
#   BASE           a Debian-based image with Python 3.11 and its venv module (python:3.11-slim, or a local one
#                  made by scripts/container-base.sh)
#   TORCH_INDEX    where the CPU torch wheel comes from: a package index URL, or a folder of wheels mounted
#                  into the build (`podman build -v /opt/wheels:/wheels:ro --build-arg TORCH_INDEX=/wheels`)
#   PIP_CA_BUNDLE  a CA bundle for pip, mounted read-only, where the index is reached through a TLS proxy
ARG BASE=python:3.11-slim

# ---- build: a venv in /opt/venv with torch and the service; the runtime stage takes only the venv.
FROM ${BASE} AS build
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu
ARG PIP_CA_BUNDLE=
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
# A C++ compiler for this stage only: fpsample >= 1.0 is on PyPI as source only. Python's headers too
# where the base lacks them (Debian's python3; python:3.11-slim has its own). The runtime stage has neither.
# hadolint ignore=DL3008
RUN set -eu; \
    set -- g++; \
    inc=$(python3 -c "import sysconfig; print(sysconfig.get_paths()['include'])"); \
    if [ ! -f "$inc/Python.h" ]; then set -- "$@" python3-dev; fi; \
    apt-get update; \
    apt-get install -y --no-install-recommends "$@"; \
    rm -rf /var/lib/apt/lists/*
# A venv, not the system site-packages: Debian's python3 refuses `pip install` outside one (PEP 668).
RUN python3 -m venv /opt/venv
WORKDIR /src

# The CPU-only torch wheel of the pinned version first (a plain `torch` would pull a multi-GB CUDA build):
# from the index, or from the wheel folder (its dependencies then from the default index). The import
# check fails the build if a CUDA build slipped in. DL3013 off: "$@" holds pip options, not packages.
# hadolint ignore=DL3013
RUN set -eu; \
    case "$TORCH_INDEX" in /*) set -- --find-links "$TORCH_INDEX" ;; *) set -- --index-url "$TORCH_INDEX" ;; esac; \
    if [ -n "$PIP_CA_BUNDLE" ]; then export PIP_CERT="$PIP_CA_BUNDLE"; fi; \
    pip install --no-cache-dir torch==2.13.0 "$@"; \
    python -W ignore -c "import sys, torch; sys.exit('CUDA torch %s' % torch.__version__ if torch.version.cuda else 0)"

COPY pyproject.toml README.md ./
COPY terrain_spec/ terrain_spec/
COPY service/ service/
# The local project (its pins live in pyproject.toml), hence DL3013 off. PIP_CERT, not --cert: pip's
# build-isolation subprocess (setuptools for the project) reads the environment, not the parent's options.
# Then torch's C++ headers, CMake files, C++ test binaries and protoc go (~140 MB: only extension builds
# and torch's own tests use them; torch_shm_manager stays), and pip itself: the runtime installs nothing.
# hadolint ignore=DL3013
RUN set -eu; \
    if [ -n "$PIP_CA_BUNDLE" ]; then export PIP_CERT="$PIP_CA_BUNDLE"; fi; \
    pip install --no-cache-dir ".[serve]"; \
    site=$(python -c "import sysconfig; print(sysconfig.get_paths()['purelib'])"); \
    rm -rf "$site/torch/include" "$site/torch/share/cmake" "$site/torch/test" "$site"/torch/bin/test_* \
        "$site"/torch/bin/*Test "$site"/torch/bin/protoc*; \
    pip uninstall --yes pip

# ---- runtime: the base, the venv, the model store; no compilers, no pip, no caches, no sources.
FROM ${BASE}
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PATH=/opt/venv/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
COPY --from=build /opt/venv /opt/venv

# The shipped model store; mount another one over /models (read-only is fine: the service never writes).
COPY model_store/ /models/

RUN useradd --system --uid 10001 --no-create-home --shell /usr/sbin/nologin terrain
USER 10001

# Zenoh on all interfaces: a container's loopback cannot be reached through `-p 7447:7447`. It has no
# authentication until TERRAIN_ZENOH_DICTIONARY_FILE or TLS is set (docs/zenoh.md, "Security"); with
# TERRAIN_API_KEY set the service refuses to start without it.
ENV TERRAIN_HTTP_HOST=0.0.0.0 \
    TERRAIN_HTTP_PORT=8000 \
    TERRAIN_MODEL_STORE=/models \
    TERRAIN_ZENOH_LISTEN='["tcp/0.0.0.0:7447"]'
VOLUME ["/models"]
EXPOSE 8000 7447

# Ready = a model is loaded and warmed up (the image has no curl: use Python).
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; u = 'http://127.0.0.1:%s/v2/health/ready' % os.environ.get('TERRAIN_HTTP_PORT', '8000'); sys.exit(0 if urllib.request.urlopen(u, timeout=2).status == 200 else 1)"]

# SIGTERM (docker stop): stop accepting, finish accepted requests, exit.
STOPSIGNAL SIGTERM
CMD ["python", "-m", "service"]
