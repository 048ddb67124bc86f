# syntax=docker/dockerfile:1
# Saucer HIL: one image for the three processes (hil-plant, hil-fc, hil-gcs) and the offline
# tools (hil-sim, hil-design). Build from the repository root:
#
#     docker build -f docker/Dockerfile -t saucer-hil .
#
# or let docker/compose.yaml build it. Written without a Docker engine at hand: not built here
# (tests/test_docker.py checks its structure only).

FROM python:3.11-slim

# MAVLINK20=1: pymavlink speaks MAVLink 2 (the project's modules also set it on import).
# RERUN_ANALYTICS=0 as in the Makefile. No secrets of any kind go into this image.
ENV MAVLINK20=1 \
    RERUN_ANALYTICS=0 \
    PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

# A non-root user; in group dialout so that a serial device handed to the container (PX4 HITL,
# /dev/ttyACM0) can be opened.
RUN useradd --create-home --home-dir /home/saucer --shell /bin/bash --groups dialout saucer \
    && mkdir -p /runs \
    && chown saucer:saucer /runs

# Only what the package needs (pyproject.toml names README.md as its readme); the wheel is
# built from this copy and the copy removed.
COPY pyproject.toml README.md /tmp/src/
COPY plant/ /tmp/src/plant/
COPY controller/ /tmp/src/controller/
COPY hil/ /tmp/src/hil/
COPY ground_station/ /tmp/src/ground_station/
RUN pip install /tmp/src && rm -rf /tmp/src

USER saucer
WORKDIR /home/saucer

# Run the controller design once at build time (about 15 s) so that hil-fc and hil-sim start
# with the paper's gains instead of designing them at every container start.
RUN hil-design --out /home/saucer/saucer_gains.json
ENV SAUCER_GAINS=/home/saucer/saucer_gains.json

# Simulator link (PX4 simulator API, TCP), ground stations (QGroundControl), API clients (MAVSDK).
EXPOSE 4560/tcp 14550/udp 14540/udp

VOLUME ["/runs"]

# The entry points (hil-plant, hil-fc, hil-gcs, hil-sim, hil-design, hil-demo) are on PATH.
# Inside a container a server must bind 0.0.0.0 to be reachable from other containers or from
# a published port: compose.yaml passes e.g. --link tcpin:0.0.0.0:4560.
CMD ["hil-plant", "--help"]
