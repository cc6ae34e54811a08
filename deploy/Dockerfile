# syntax=docker/dockerfile:1
# Image for every m3p2i service: bridge, observer, aip, m3p2i, worker, disturbance.
# Build from the repository root (the repository root is the package):
#   docker build -f deploy/Dockerfile -t m3p2i-aip .
# Run one service:
#   docker run --rm --env-file deploy/env/worker.env m3p2i-aip serve worker
FROM python:3.11-slim

# libosmesa6: software OpenGL so MuJoCo can render offscreen without a display.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libosmesa6 \
    && rm -rf /var/lib/apt/lists/*

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=osmesa \
    PYOPENGL_PLATFORM=osmesa

RUN groupadd --system --gid 10001 m3p2i \
    && useradd --system --uid 10001 --gid m3p2i --create-home --home-dir /home/m3p2i m3p2i

WORKDIR /src
COPY . /src
RUN pip install /src \
    && mkdir -p /etc/m3p2i/zenoh \
    && cp /src/deploy/zenoh/*.json5 /etc/m3p2i/zenoh/ \
    && rm -rf /src/build

# Default Zenoh settings; docker-compose and --env-file override them.
ENV M3P2I_MODE=client \
    M3P2I_CONNECT=tcp/router:7447 \
    M3P2I_ZENOH_CONFIG=/etc/m3p2i/zenoh/client.json5

USER m3p2i
WORKDIR /home/m3p2i

ENTRYPOINT ["m3p2i"]
CMD ["--help"]
