# A Zenoh router, the daemon, the robot adapter and a replay source, all from one image.
#   docker compose -f docker/compose.yaml up --build
# Models: put <stream>.npz (or default.npz) in ./models (train with `intentd train ... --out models/default.npz`).
# Data for the replay source: ../shared/data-style EEGMMIDB layout mounted at /data.
name: intentd
x-intentd: &intentd
  build: { context: .., dockerfile: docker/Dockerfile }
  image: intentd:latest
  environment: &env
    INTENTD__BUS__MODE: client
    INTENTD__BUS__CONNECT: '["tcp/router:7447"]'
    INTENTD__BUS__MULTICAST_SCOUTING: "false"
  depends_on: [router]
  restart: unless-stopped

services:
  router:
    image: intentd:latest
    build: { context: .., dockerfile: docker/Dockerfile }
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--no-multicast"]
    ports: ["7447:7447"]
    restart: unless-stopped

  daemon:
    <<: *intentd
    command: ["run", "--config", "/opt/intentd/config.yaml"]
    environment:
      <<: *env
      INTENTD__SERVICE__MODEL_DIR: /models
      INTENTD__SERVICE__DEFAULT_MODEL: /models/default.npz
    volumes: ["../models:/models:ro"]

  robot:
    <<: *intentd
    command: ["robot", "--config", "/opt/intentd/config.yaml"]

  replay:
    <<: *intentd
    command: ["replay", "--dataset", "eegmmidb", "--subject", "1", "--runs", "11",
              "--data-path", "/data", "--stream", "subject01", "--loop"]
    volumes: ["../../shared/data:/data:ro"]
