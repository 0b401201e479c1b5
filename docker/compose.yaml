# PX4's published SITL image in external-simulator mode beside a harness container.
#
#   docker compose -f docker/compose.yaml up
#
# The two services share one network namespace (px4 uses `network_mode: service:harness`), so
# PX4's defaults hold unchanged: simulator_mavlink connects to TCP localhost:4560, where the
# harness's HIL bridge listens, and the offboard link sends to UDP localhost:14540, where MAVSDK
# listens. PX4_SIM_MODEL=none_iris selects the quadrotor airframe with the MAVLink simulator
# (plain `none` would start the built-in SIH physics instead).
name: uavsar-px4

services:
  harness:
    build:
      context: ..
      dockerfile: docker/Dockerfile.harness
    image: uavsar-harness:latest
    environment:
      UAVSAR_PX4_EXTERNAL: "1"            # PX4 runs in the px4 service: the harness does not start one
      UAVSAR_SIM_HOST: "0.0.0.0"
    command: ["python", "-m", "harness.flight.external", "--mission", "proof", "--aiding", "truth"]
    volumes:
      - ../runs:/work/runs                # flight logs and metrics come back to the checkout

  px4:
    image: ${PX4_SITL_IMAGE:-px4io/px4-sitl:v1.17.0}
    depends_on: [harness]
    network_mode: "service:harness"
    environment:
      PX4_SIM_MODEL: none_iris
      PX4_SIM_SPEED_FACTOR: "1"
    tty: true
