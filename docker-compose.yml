# SITL with docker compose: `docker compose up` flies the paper scenario.
# The plant sends its companion link to companion:14540 (as PX4 SITL sends to 14540) and its GCS
# link to ${GCS_HOST}:14550; the companion connects to the plant's zenoh endpoint for frames.
# Run folders land in ./runs on the host. Optional: `docker compose --profile gcs up` adds a
# headless MAVProxy that forwards the GCS link to the host's UDP 14550 for QGroundControl:
#   GCS_URL=udpout:gcs:14550 docker compose --profile gcs up
# The companion starts first (so the name `companion` resolves for the plant's udpout) and
# keeps trying to reach the plant's zenoh endpoint until the plant is up.
name: skyservo

x-common: &common
  build: .
  image: skyservo:latest
  volumes:
    - ./runs:/runs
  networks:
    - sitl

services:
  plant:
    <<: *common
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
    entrypoint: ["sh", "-c"]
    command:
      - >-
        exec skyservo plant --scenario "$$SCENARIO" --mavlink "$$COMPANION_URL" --gcs "$$GCS_URL"
        --zenoh-listen "$$ZENOH_LISTEN" --wait-for-companion --lockstep --out "$$RUN_DIR"

  companion:
    <<: *common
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
    networks:
      - sitl
    environment:
      GCS_LISTEN: ${GCS_LISTEN:-udpin:0.0.0.0:14550}
      GCS_FORWARD: ${GCS_FORWARD:-udp:host.docker.internal:14550}
    extra_hosts:
      - "host.docker.internal:host-gateway"
    entrypoint: ["sh", "-c"]
    command:
      - >-
        pip install --quiet mavproxy &&
        exec mavproxy.py --master "$$GCS_LISTEN" --out "$$GCS_FORWARD" --non-interactive
        --state-basedir /tmp < /dev/null

networks:
  sitl:
    driver: bridge
