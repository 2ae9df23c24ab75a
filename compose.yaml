# A Zenoh router, three service replicas and an HTTP load balancer.
#   docker compose up --build
# HTTP clients use the load balancer:   http://localhost:8000/v1/models/pointr-terrain/predict
# Zenoh clients / robots use the router: tcp/localhost:7447 (queryable terrain/pointr-terrain/predict,
#   streams robot/<id>/lidar/points -> robot/<id>/terrain/{predicted,extended})
name: terrain

x-service: &service
  build:
    context: .
    args:  # the Dockerfile's build arguments (scripts/container-check.sh, docs/service.md "Container")
      BASE: ${TERRAIN_BASE:-python:3.11-slim}
      TORCH_INDEX: ${TERRAIN_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}
  image: terrain-extension:latest
  restart: unless-stopped
  depends_on:
    zenoh-router:
      condition: service_started
  volumes:
    - ./model_store:/models:ro  # new version folders appear in every replica and are swapped in
  stop_grace_period: 40s  # > TERRAIN_GRACEFUL_TIMEOUT_S: accepted requests finish on docker stop

services:
  zenoh-router:
    # Open to anyone who reaches :7447; to require logins / TLS, see docs/zenoh.md "Security".
    image: eclipse/zenoh:1.9.0  # any Zenoh 1.x router; the service uses eclipse-zenoh 1.x
    restart: unless-stopped
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports:
      - "7447:7447"

  # HTTP + Zenoh queryable replicas. Zenoh clients of the router; a query for terrain/<model>/predict is
  # answered by one of them. They do not subscribe to the robot streams (else each scan would be answered
  # three times): the `streams` service below does.
  terrain:
    <<: *service
    environment:
      TERRAIN_ZENOH_MODE: client
      TERRAIN_ZENOH_CONNECT: '["tcp/zenoh-router:7447"]'
      TERRAIN_ZENOH_LISTEN: "[]"
      TERRAIN_ZENOH_STREAM_ENABLED: "false"
      TERRAIN_GRACEFUL_TIMEOUT_S: "30"
    deploy:
      replicas: 3

  # One replica for the latest-only robot streams (stream order and "latest only" need a single consumer).
  streams:
    <<: *service
    environment:
      TERRAIN_ZENOH_MODE: client
      TERRAIN_ZENOH_CONNECT: '["tcp/zenoh-router:7447"]'
      TERRAIN_ZENOH_LISTEN: "[]"
      TERRAIN_ZENOH_STREAM_ENABLED: "true"

  lb:
    image: nginx:1.28-alpine  # >= 1.27.3: `resolve` in open-source nginx
    restart: unless-stopped
    depends_on:
      terrain:
        condition: service_healthy
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8000:8000"
