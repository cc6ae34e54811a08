# The full m3p2i stack on one machine: a Zenoh router and one container per service.
#
#   docker-compose up -d --build
#   docker-compose up -d --scale worker=4     # more rollout workers
#   docker-compose logs -f m3p2i
#
# Settings are environment variables (M3P2I_*); the shell or a .env file next to
# this file overrides the ${...} defaults below. See deploy/README.md.
# Written for the Compose Specification (no top-level `version:`), accepted by
# docker-compose 1.29 (Debian 12) and by `docker compose` v2.

x-m3p2i-env: &m3p2i-env
  M3P2I_MODE: client
  M3P2I_CONNECT: tcp/router:7447
  M3P2I_ZENOH_CONFIG: /etc/m3p2i/zenoh/client.json5
  M3P2I_ROBOT: ${M3P2I_ROBOT:-robot0}
  M3P2I_SCENARIO: ${M3P2I_SCENARIO:-push-pull}
  M3P2I_POOL: ${M3P2I_POOL:-default}
  M3P2I_CLOCK: ${M3P2I_CLOCK:-realtime}
  MUJOCO_GL: osmesa

x-m3p2i-service: &m3p2i-service
  image: ${M3P2I_IMAGE:-m3p2i-aip:latest}
  build:
    context: .
    dockerfile: deploy/Dockerfile
  environment: *m3p2i-env
  volumes:
    - ./deploy/zenoh:/etc/m3p2i/zenoh:ro
  # Start after the router container; the client config retries the connection
  # and exits on failure, and the restart policy brings the service back.
  depends_on:
    - router
  restart: unless-stopped
  init: true
  stop_grace_period: 10s
  # Healthy while the router is reachable from this container.
  healthcheck:
    test:
      - CMD
      - python
      - -c
      - "import socket; socket.create_connection(('router', 7447), 2).close()"
    interval: 15s
    timeout: 5s
    retries: 3
    start_period: 20s
  logging:
    driver: json-file
    options:
      max-size: 10m
      max-file: "3"

services:
  router:
    # The official Zenoh router, pinned to the version of the eclipse-zenoh wheel.
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      # Published so that a robot bridge on another host can connect.
      - "7447:7447/tcp"
    environment:
      RUST_LOG: ${RUST_LOG:-info}
    restart: unless-stopped
    init: true
    healthcheck:
      # Reported in `docker-compose ps`; services do not wait on it, so a
      # missing nc in a future image cannot block the stack.
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447"]
      interval: 5s
      timeout: 3s
      retries: 10
      start_period: 5s
    logging:
      driver: json-file
      options:
        max-size: 10m
        max-file: "3"

  bridge:
    <<: *m3p2i-service
    command: ["serve", "bridge"]

  observer:
    <<: *m3p2i-service
    command: ["serve", "observer"]

  aip:
    <<: *m3p2i-service
    command: ["serve", "aip"]

  m3p2i:
    <<: *m3p2i-service
    command: ["serve", "m3p2i"]

  # Stateless rollout workers: no container_name and no published ports, so
  # `docker-compose up --scale worker=N` starts N of them.
  worker:
    <<: *m3p2i-service
    command: ["serve", "worker"]

  disturbance:
    <<: *m3p2i-service
    command: ["serve", "disturbance"]
