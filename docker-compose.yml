# rndf as containers: the eclipse/zenoh router plus one container per service (client-mode
# sessions connecting to the router). The same processes and configuration keys as `rndf up`
# (deploy/services.toml); tests/test_deploy.py keeps the two in step.
#   docker compose up                                  # CPU
#   docker compose --profile gpu up --scale descriptor=0  # descriptor on a GPU instead
#   docker compose up --scale descriptor=3             # several descriptor replicas share the load
x-service: &service
  restart: unless-stopped
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"
    healthcheck:
      test: ["CMD-SHELL", "nc -z localhost 7447"]
      interval: 5s
      timeout: 3s
      retries: 10

  perception:
    <<: *service
    build:
      context: .
      dockerfile: deploy/docker/perception.Dockerfile
    image: rndf/perception:0.1.0
    command: ["rndf-perception"]
    environment:
      RNDF_ZENOH_CONNECT: tcp/router:7447
      RNDF_PERCEPTION_WORKERS: "2"
    healthcheck:
      test: ["CMD", "python", "-m", "rndf_protocol.health", "perception"]
      interval: 10s
      timeout: 5s
      retries: 6

  descriptor:
    <<: *service
    build:
      context: .
      dockerfile: deploy/docker/descriptor.Dockerfile
    image: rndf/descriptor:0.1.0
    command: ["rndf-descriptor"]
    environment:
      RNDF_ZENOH_CONNECT: tcp/router:7447
      RNDF_DESCRIPTOR_WORKERS: "2"
      RNDF_DESCRIPTOR_DEVICE: "auto"
    healthcheck:
      test: ["CMD", "python", "-m", "rndf_protocol.health", "descriptor"]
      interval: 10s
      timeout: 5s
      retries: 6

  solver:
    <<: *service
    build:
      context: .
      dockerfile: deploy/docker/solver.Dockerfile
    image: rndf/solver:0.1.0
    command: ["rndf-solver"]
    environment:
      RNDF_ZENOH_CONNECT: tcp/router:7447
      RNDF_SOLVER_WORKERS: "2"
    healthcheck:
      test: ["CMD", "python", "-m", "rndf_protocol.health", "solver"]
      interval: 10s
      timeout: 5s
      retries: 6

  grasp:
    <<: *service
    build:
      context: .
      dockerfile: deploy/docker/grasp.Dockerfile
    image: rndf/grasp:0.1.0
    command: ["rndf-grasp"]
    environment:
      RNDF_ZENOH_CONNECT: tcp/router:7447
      RNDF_GRASP_WORKERS: "2"
    healthcheck:
      test: ["CMD", "python", "-m", "rndf_protocol.health", "grasp"]
      interval: 10s
      timeout: 5s
      retries: 6

  planner:
    <<: *service
    build:
      context: .
      dockerfile: deploy/docker/planner.Dockerfile
    image: rndf/planner:0.1.0
    command: ["rndf-planner"]
    environment:
      RNDF_ZENOH_CONNECT: tcp/router:7447
      RNDF_PLANNER_WORKERS: "2"
    healthcheck:
      test: ["CMD", "python", "-m", "rndf_protocol.health", "planner"]
      interval: 10s
      timeout: 5s
      retries: 6

  sim:
    <<: *service
    build:
      context: .
      dockerfile: deploy/docker/sim.Dockerfile
    image: rndf/sim:0.1.0
    command: ["rndf-sim"]
    environment:
      RNDF_ZENOH_CONNECT: tcp/router:7447
      RNDF_SIM_WORKERS: "1"
    healthcheck:
      test: ["CMD", "python", "-m", "rndf_protocol.health", "sim"]
      interval: 10s
      timeout: 5s
      retries: 6

  # the descriptor on a GPU (compose device reservation); start with --profile gpu
  descriptor-gpu:
    <<: *service
    profiles: ["gpu"]
    build:
      context: .
      dockerfile: deploy/docker/descriptor.Dockerfile
    image: rndf/descriptor:0.1.0
    command: ["rndf-descriptor"]
    environment:
      RNDF_ZENOH_CONNECT: tcp/router:7447
      RNDF_DESCRIPTOR_WORKERS: "2"
      RNDF_DESCRIPTOR_DEVICE: "cuda"
    healthcheck:
      test: ["CMD", "python", "-m", "rndf_protocol.health", "descriptor"]
      interval: 10s
      timeout: 5s
      retries: 6
    deploy:
      resources:
        reservations:
          devices:
            - driver: nvidia
              count: 1
              capabilities: [gpu]
