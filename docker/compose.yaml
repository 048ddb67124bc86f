# Saucer HIL in containers: the three processes of docs/architecture.md on one network.
#
#   docker compose -f docker/compose.yaml up --build        # plant + fc + gcs (simulated loop)
#   docker compose -f docker/compose.yaml up plant-hitl     # PX4 HITL on /dev/ttyACM0, no fc
#
# Written without a Docker engine at hand: not built or run here (tests/test_docker.py checks
# its structure only).
#
# Binding: every process binds 127.0.0.1 unless told otherwise. Inside a container 127.0.0.1 is
# the container's own loopback, unreachable from the other containers and from Docker's port
# publishing, so the servers below are told to bind 0.0.0.0 (all interfaces *of the container*).
# What the host exposes is decided by `ports:`, and every published port is bound to the host's
# 127.0.0.1 only: nothing is reachable from other machines. See docs/px4.md, "Security".

x-saucer: &saucer
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: saucer-hil:latest
  init: true
  networks: [hil]

services:
  # Simulation computer: PX4 simulator API server (TCP 4560), paced to the wall clock, under
  # SCHED_FIFO as PX4 runs on Linux (hil/realtime.py; without SYS_NICE it says so and runs at
  # normal priority).
  plant:
    <<: *saucer
    command: ["hil-plant", "--realtime", "--link", "tcpin:0.0.0.0:4560", "--bind", "0.0.0.0",
              "--rt-priority", "20"]
    cap_add: [SYS_NICE]
    ports:
      # a PX4 SITL on the host (make px4_sitl none_iris) can connect to 127.0.0.1:4560
      - "127.0.0.1:4560:4560/tcp"

  # Flight-control computer: our H2/H-infinity controller, client of the plant. Telemetry to the
  # station's monitor (14550) and to its API port (14540, for hil-gcs takeoff/land).
  fc:
    <<: *saucer
    command:
      - hil-fc
      - --sim
      - tcp:plant:4560
      - --gcs
      - udpout:gcs:14550
      - --gcs
      - udpout:gcs:14540
    depends_on: [plant, gcs]

  # Monitoring station: logs every message to /runs/flight.tlog and a Rerun recording
  # /runs/flight.rrd (no display in a container: no viewer is spawned).
  gcs:
    <<: *saucer
    command: ["hil-gcs", "monitor", "--connect", "udpin:0.0.0.0:14550", "--out", "/runs",
              "--bind", "0.0.0.0"]
    volumes:
      - runs:/runs
    ports:
      # a flight controller on the host (hil-fc, PX4 SITL) sending to 127.0.0.1:14550 / :14540
      - "127.0.0.1:14550:14550/udp"
      - "127.0.0.1:14540:14540/udp"

  # PX4 HITL: the plant on the autopilot's USB serial port; our fc is left out (PX4 is the flight
  # controller). Profile "hitl": start it by name, `docker compose up plant-hitl`; plain
  # `docker compose --profile hitl up` would also start the default services above.
  plant-hitl:
    <<: *saucer
    profiles: [hitl]
    command:
      - hil-plant
      - --realtime
      - --link
      - /dev/ttyACM0
      - --baud
      - "921600"
      - --no-truth  # PX4 HITL would take HIL_STATE_QUATERNION as its own state estimate
    devices:
      - /dev/ttyACM0:/dev/ttyACM0
    group_add:
      - dialout  # the device's group on the host must match (Debian/Ubuntu: dialout, gid 20)

networks:
  hil: {}

volumes:
  runs: {}
