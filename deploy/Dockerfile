# Image of every m3p2i service: bridge, observer, aip, m3p2i, worker, disturbance,
# and the router (`m3p2i serve router`, behind the zenohd-compatible entry point
# /usr/local/bin/zenohd that docker-compose.offline.yml uses).
#
# Build it with scripts/build-images.sh, which picks the base (python:3.11-slim
# when a registry answers, else a Debian bookworm made with debootstrap) and hands
# this machine's pip configuration to the build as BuildKit secrets, so that none
# of it stays in the image. By hand, from the repository root (BuildKit needed):
#   DOCKER_BUILDKIT=1 docker build -f deploy/Dockerfile -t m3p2i-aip .
#   DOCKER_BUILDKIT=1 docker build -f deploy/Dockerfile --build-arg BASE_IMAGE=<debian> \
#     --secret id=pip_conf,src=<pip.conf> -t m3p2i-aip .
# Run one service:
#   docker run --rm --env-file deploy/env/worker.env m3p2i-aip serve worker
#
# No `# syntax=` line: it would pull the Dockerfile frontend from a registry;
# the frontend built into BuildKit (Docker >= 18.09) knows RUN --mount.

# Any Debian-based image with Python >= 3.11 as python3, or a bare Debian
# bookworm (python3 and python3-venv are installed then).
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ARG DEBIAN_FRONTEND=noninteractive

# libosmesa6: software OpenGL so MuJoCo renders offscreen without a display
# (MUJOCO_GL=osmesa). python3 + venv only where the base has none (bare Debian).
RUN set -eu; \
    pkgs="libosmesa6 ca-certificates"; \
    if ! python3 -c 'import sys, ensurepip, venv; assert sys.version_info >= (3, 11)' \
        2>/dev/null; then pkgs="$pkgs python3 python3-venv"; fi; \
    apt-get update; \
    apt-get install -y --no-install-recommends $pkgs; \
    rm -rf /var/lib/apt/lists/* /var/cache/apt/archives/*.deb /var/log/apt /var/log/dpkg.log; \
    python3 -c 'import sys; assert sys.version_info >= (3, 11), sys.version'; \
    python3 -m venv /opt/venv

ENV PATH=/opt/venv/bin:$PATH \
    VIRTUAL_ENV=/opt/venv \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=osmesa \
    PYOPENGL_PLATFORM=osmesa \
    NUMBA_CACHE_DIR=/opt/numba-cache

RUN groupadd --system --gid 10001 m3p2i \
    && useradd --system --uid 10001 --gid m3p2i --create-home --home-dir /home/m3p2i m3p2i

# The package, installed from the build context mounted for this step only (the
# source is not copied into the image). The pip configuration of the build
# machine (index, certificate bundle, constraints) comes as secrets: files under
# /run/secrets for this step only, neither in a layer nor in the history. Without
# them (a machine with plain access to PyPI) PIP_CONFIG_FILE names no file and
# pip uses its defaults. The numba-compiled parts (core/numerics.py, the scenarios'
# cost kernels) are compiled into NUMBA_CACHE_DIR here, so that no service compiles
# them at its start; the service user owns the cache (numba compiles into it again on
# another CPU model).
RUN --mount=type=bind,source=.,target=/src,rw \
    --mount=type=secret,id=pip_conf \
    --mount=type=secret,id=pip_cert \
    --mount=type=secret,id=pip_constraints \
    PIP_CONFIG_FILE=/run/secrets/pip_conf pip install /src \
    && mkdir -p /etc/m3p2i/zenoh \
    && cp /src/deploy/zenoh/*.json5 /etc/m3p2i/zenoh/ \
    && install -m 0755 /src/deploy/zenohd /usr/local/bin/zenohd \
    && find /opt/venv -name __pycache__ -prune -exec rm -rf {} + \
    && m3p2i serve router --help >/dev/null \
    && mkdir -p "$NUMBA_CACHE_DIR" \
    && python3 -c 'import m3p2i_aip.scenarios.pick_place.scenario, m3p2i_aip.scenarios.push_pull.scenario' \
    && chown -R 10001:10001 "$NUMBA_CACHE_DIR"

# Default Zenoh settings; docker-compose and --env-file override them.
ENV M3P2I_MODE=client \
    M3P2I_CONNECT=tcp/router:7447 \
    M3P2I_ZENOH_CONFIG=/etc/m3p2i/zenoh/client.json5

USER m3p2i
WORKDIR /home/m3p2i

ENTRYPOINT ["m3p2i"]
CMD ["--help"]
