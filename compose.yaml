# pipescan: the robot stack and the base-station stack, from one image (Dockerfile).
#
#   pipescan certs deploy/certs --base-san DNS:base-station     # once; keys stay out of git
#   docker compose --profile robot up -d                         # on the robot's computer
#   docker compose --profile base up -d                          # on the base station
#   docker compose --profile base run --rm status                # what is alive on both sides
#
# Both profiles on one machine also work (a bench set-up): the robot router then reaches the base
# router over the `link` network, where the base router answers as base-station.
#
# Each side's services share their router's network namespace (network_mode: service:...), so
# they reach it on 127.0.0.1:7447 and nothing but the routers is on a network. The robot router
# dials the base over mutual TLS; the base router's TLS port is the only way in (deploy/zenoh/).
# Placement follows services/graph.yaml (`side`); tests/deploy/test_compose.py checks it.
name: pipescan

x-service: &service
  image: pipescan:latest
  build: { context: ., dockerfile: Dockerfile }
  restart: unless-stopped
  stop_grace_period: 30s          # services drain on SIGTERM (docs/ARCHITECTURE.md)
  environment:
    PYTHONUNBUFFERED: "1"

services:
  # ---------------------------------------------------------------- robot
  zenoh-robot:
    <<: *service
    profiles: [robot]
    labels: { org.pipescan.side: robot }
    command: ["pipescan", "router", "--zenoh-config", "/etc/pipescan/zenoh/robot-router.json5"]
    networks: [link]
    volumes:
      - ./deploy/zenoh/robot-router.json5:/etc/pipescan/zenoh/robot-router.json5:ro
      - ./deploy/certs/ca.pem:/etc/pipescan/certs/ca.pem:ro
      - ./deploy/certs/robot.pem:/etc/pipescan/certs/robot.pem:ro
      - ./deploy/certs/robot.key:/etc/pipescan/certs/robot.key:ro

  acquisition_bridge:
    <<: *service
    profiles: [robot]
    labels: { org.pipescan.side: robot }
    command: ["pipescan", "service", "acquisition_bridge", "--config", "/etc/pipescan/acquisition_bridge.yaml"]
    network_mode: "service:zenoh-robot"
    depends_on: [zenoh-robot]
    devices:                        # the Teensy 4.1 (TVS) and the Arduino MEGA (drive)
      - "${PIPESCAN_TVS_DEVICE:-/dev/ttyACM0}:/dev/pipescan-tvs"
      - "${PIPESCAN_ROBOT_DEVICE:-/dev/ttyACM1}:/dev/pipescan-robot"
    volumes:
      - ./deploy/site/robot/acquisition_bridge.yaml:/etc/pipescan/acquisition_bridge.yaml:ro

  pose_estimator:
    <<: *service
    profiles: [robot]
    labels: { org.pipescan.side: robot }
    command: ["pipescan", "service", "pose_estimator", "--config", "/etc/pipescan/pose_estimator.yaml"]
    network_mode: "service:zenoh-robot"
    depends_on: [zenoh-robot]
    volumes:
      - ./deploy/site/robot/pose_estimator.yaml:/etc/pipescan/pose_estimator.yaml:ro

  inspection_controller:
    <<: *service
    profiles: [robot]
    labels: { org.pipescan.side: robot }
    command: ["pipescan", "service", "inspection_controller", "--config", "/etc/pipescan/inspection_controller.yaml"]
    network_mode: "service:zenoh-robot"
    depends_on: [zenoh-robot]
    volumes:
      - ./deploy/site/robot/inspection_controller.yaml:/etc/pipescan/inspection_controller.yaml:ro

  robot-archiver:                   # the robot keeps its own archive, whatever the link does
    <<: *service
    stop_grace_period: 90s          # it serves the base archiver's last fetches before it stops
    profiles: [robot]
    labels: { org.pipescan.side: robot }
    command: ["pipescan", "service", "archiver", "--config", "/etc/pipescan/archiver.yaml"]
    network_mode: "service:zenoh-robot"
    depends_on: [zenoh-robot]
    volumes:
      - ./deploy/site/robot/archiver.yaml:/etc/pipescan/archiver.yaml:ro
      - robot-archive:/var/lib/pipescan

  # ---------------------------------------------------------------- base station
  zenoh-base:
    <<: *service
    profiles: [base]
    labels: { org.pipescan.side: base }
    command: ["pipescan", "router", "--zenoh-config", "/etc/pipescan/zenoh/base-router.json5"]
    networks:
      link:
        aliases: [base-station]     # the name in the base certificate (--base-san DNS:base-station)
    ports:
      - "7448:7448"                 # TLS only; 7447 listens on the container's loopback
    volumes:
      - ./deploy/zenoh/base-router.json5:/etc/pipescan/zenoh/base-router.json5:ro
      - ./deploy/certs/ca.pem:/etc/pipescan/certs/ca.pem:ro
      - ./deploy/certs/base.pem:/etc/pipescan/certs/base.pem:ro
      - ./deploy/certs/base.key:/etc/pipescan/certs/base.key:ro

  cloud_assembler:
    <<: *service
    profiles: [base]
    labels: { org.pipescan.side: base }
    command: ["pipescan", "service", "cloud_assembler", "--config", "/etc/pipescan/cloud_assembler.yaml"]
    network_mode: "service:zenoh-base"
    depends_on: [zenoh-base]
    volumes:
      - ./deploy/site/base/cloud_assembler.yaml:/etc/pipescan/cloud_assembler.yaml:ro

  segmenter:
    <<: *service
    profiles: [base]
    labels: { org.pipescan.side: base }
    command: ["pipescan", "service", "segmenter", "--config", "/etc/pipescan/segmenter.yaml"]
    network_mode: "service:zenoh-base"
    depends_on: [zenoh-base]
    volumes:
      - ./deploy/site/base/segmenter.yaml:/etc/pipescan/segmenter.yaml:ro

  defect_classifier:
    <<: *service
    profiles: [base]
    labels: { org.pipescan.side: base }
    command: ["pipescan", "service", "defect_classifier", "--config", "/etc/pipescan/defect_classifier.yaml"]
    network_mode: "service:zenoh-base"
    depends_on: [zenoh-base]
    volumes:
      - ./deploy/site/base/defect_classifier.yaml:/etc/pipescan/defect_classifier.yaml:ro

  archiver:
    <<: *service
    profiles: [base]
    labels: { org.pipescan.side: base }
    command: ["pipescan", "service", "archiver", "--config", "/etc/pipescan/archiver.yaml"]
    network_mode: "service:zenoh-base"
    depends_on: [zenoh-base]
    volumes:
      - ./deploy/site/base/archiver.yaml:/etc/pipescan/archiver.yaml:ro
      - base-archive:/var/lib/pipescan

  status:                           # on demand: docker compose --profile base run --rm status
    <<: *service
    profiles: [base]
    labels: { org.pipescan.side: base, org.pipescan.tool: "true" }
    restart: "no"
    command: ["pipescan", "status", "--config", "/etc/pipescan/status.yaml"]
    network_mode: "service:zenoh-base"
    depends_on: [zenoh-base]
    scale: 0                        # not started by `up`; `run` starts one
    volumes:
      - ./deploy/site/base/status.yaml:/etc/pipescan/status.yaml:ro

networks:
  link: {}

volumes:
  robot-archive: {}
  base-archive: {}
