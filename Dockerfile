# Terrain extension service: HTTP :8000 + Zenoh :7447, CPU-only torch, the shipped model store in /models.
#   docker build -t terrain-extension .
#   docker run --rm -p 8000:8000 -p 7447:7447 terrain-extension
#   docker run --rm -p 8000:8000 -v "$PWD/model_store:/models:ro" terrain-extension   # your own store
#   docker run --rm -p 8000:8000 -p 7447:7447 -v "$PWD/zenoh-users.txt:/run/zenoh-users.txt:ro" \
#     -e TERRAIN_ZENOH_DICTIONARY_FILE=/run/zenoh-users.txt terrain-extension   # Zenoh user/password required
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /app

# The same install steps as scripts/dev.sh: the CPU-only torch wheel of the pinned version first (a plain
# `torch` would pull a multi-GB CUDA build), then the project with its serving extra.
RUN pip install --no-cache-dir torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu

COPY pyproject.toml README.md ./
COPY terrain_spec/ terrain_spec/
COPY service/ service/
# The local project (its pins live in pyproject.toml), hence DL3013 off.
# hadolint ignore=DL3013
RUN pip install --no-cache-dir ".[serve]"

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

# Ready = a model is loaded and warmed up (the slim image has no curl: use Python).
HEALTHCHECK --interval=10s --timeout=3s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, sys, urllib.request; u = 'http://127.0.0.1:%s/v2/health/ready' % os.environ.get('TERRAIN_HTTP_PORT', '8000'); sys.exit(0 if urllib.request.urlopen(u, timeout=2).status == 200 else 1)"]

# SIGTERM (docker stop): stop accepting, finish accepted requests, exit.
STOPSIGNAL SIGTERM
CMD ["python", "-m", "service"]
