# SITL with docker compose (Compose v1 1.29 and v2; README "docker compose"):
#   docker compose up --abort-on-container-exit --exit-code-from plant
# flies the paper scenario and ends as `skyservo run` does: the plant writes metrics.json with
# the verdict into the run folder (./runs/compose on the host) and exits with the run's code,
# which --exit-code-from passes on; --abort-on-container-exit then stops the companion
# (SIGTERM: it ends cleanly, exit 0). The project name is COMPOSE_PROJECT_NAME in .env (no
# top-level `name:`, which 1.29 rejects).
# The plant sends its companion link to companion:14540 (as PX4 SITL sends to 14540) and its GCS
# link to ${GCS_URL}; the companion connects to the plant's zenoh endpoint for frames. The
# companion service runs the companion image (Dockerfile target `companion`: no PyBullet).
# Optional: the `gcs` profile adds a headless MAVProxy that forwards the GCS link to the host's
# UDP 14550 (QGroundControl):
#   GCS_URL=udpout:gcs:14550 docker compose --profile gcs up --abort-on-container-exit --exit-code-from plant
# The companion starts first (so the name `companion` resolves for the plant's udpout) and
# keeps trying to reach the plant's zenoh endpoint until the plant is up.
# DURATION / RENDERER (empty: the scenario's) shorten a flight or pick the camera renderer.

x-common: &common
  volumes:
    - ./runs:/runs
  networks:
    - sitl

services:
  plant:
    <<: *common
    build:
      context: .
      target: plant
    image: skyservo:latest
    depends_on:
      - companion
    # The companion's IPC namespace (its /dev/shm): zenoh then hands the camera frames over in
    # shared memory. Without it zenoh sends them through the socket (same bytes, ~0.2 ms more
    # per frame). Both containers run as the same user, so the segments are readable.
    ipc: "service:companion"
    environment:
      SCENARIO: ${SCENARIO:-paper}
      RUN_DIR: ${RUN_DIR:-/runs/compose}
      COMPANION_URL: ${COMPANION_URL:-udpout:companion:14540}
      GCS_URL: ${GCS_URL:-udpout:127.0.0.1:14550}
      ZENOH_LISTEN: ${ZENOH_LISTEN:-tcp/0.0.0.0:7447}
      DURATION: ${DURATION:-}
      RENDERER: ${RENDERER:-}
    entrypoint: ["sh", "-c"]
    command:
      - >-
        exec skyservo plant --scenario "$$SCENARIO" --mavlink "$$COMPANION_URL" --gcs "$$GCS_URL"
        --zenoh-listen "$$ZENOH_LISTEN" --wait-for-companion --lockstep --out "$$RUN_DIR" --verdict
        $${DURATION:+--duration "$$DURATION"} $${RENDERER:+--renderer "$$RENDERER"}

  companion:
    <<: *common
    build:
      context: .
      target: companion
    image: skyservo-companion:latest
    ipc: shareable
    environment:
      SCENARIO: ${SCENARIO:-paper}
      RUN_DIR: ${RUN_DIR:-/runs/compose}
      MAVLINK_URL: ${MAVLINK_URL:-udpin:0.0.0.0:14540}
      ZENOH_CONNECT: ${ZENOH_CONNECT:-tcp/plant:7447}
      CAMERA: ${CAMERA:-zenoh:skyservo/1/camera/down/image}
    entrypoint: ["sh", "-c"]
    command:
      - >-
        exec skyservo companion --scenario "$$SCENARIO" --mavlink "$$MAVLINK_URL" --camera "$$CAMERA"
        --zenoh-connect "$$ZENOH_CONNECT" --out "$$RUN_DIR"

  gcs:
    profiles: ["gcs"]
    image: python:3.11.7-slim-bookworm
    # MAVProxy does not act on SIGTERM as PID 1; the init forwards it, so the stop is immediate.
    init: true
    networks:
      - sitl
    environment:
      GCS_LISTEN: ${GCS_LISTEN:-udpin:0.0.0.0:14550}
      GCS_FORWARD: ${GCS_FORWARD:-udp:host.docker.internal:14550}
    extra_hosts:
      - "host.docker.internal:host-gateway"
    entrypoint: ["sh", "-c"]
    # The headless install of the Makefile's mavproxy-venv (the full dependency set pulls the
    # GUI OpenCV, matplotlib and vtk).
    command:
      - >-
        pip install --quiet --root-user-action=ignore pyserial &&
        pip install --quiet --root-user-action=ignore --no-deps mavproxy pymavlink &&
        exec mavproxy.py --master "$$GCS_LISTEN" --out "$$GCS_FORWARD" --non-interactive
        --state-basedir /tmp < /dev/null

networks:
  sitl:
    driver: bridge
