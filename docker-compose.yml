# rndf as containers: a Zenoh router plus one container per service (client-mode sessions
# connecting to the router). The same processes and configuration keys as `rndf up`
# (deploy/services.toml); tests/test_deploy.py keeps the two in step, and `make compose-check`
# builds and runs it all on this machine.
#   docker compose up                                     # CPU
#   docker compose --profile gpu up --scale descriptor=0  # the descriptor on a GPU instead
#   docker compose up --scale descriptor=3                # several descriptor replicas share the load
# Images build FROM ${RNDF_BASE_IMAGE} (python:3.11-slim by default; `make compose-check` makes a
# stand-in from Debian packages where no registry can be pulled from). The router is rndf's own
# (deploy/docker/router.Dockerfile); RNDF_ROUTER_IMAGE=eclipse/zenoh:1.10.2 runs the official one.
x-build: &build
  context: .
  network: host  # pip and apt reach the package registries through the host
  args:
    BASE: ${RNDF_BASE_IMAGE:-python:3.11-slim}

x-service: &service
  restart: unless-stopped
  depends_on:
    router:
      condition: service_healthy

services:
  router:
    image: ${RNDF_ROUTER_IMAGE:-rndf/router:0.1.0}
    build:
      <<: *build
      dockerfile: deploy/docker/router.Dockerfile
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes:
      - ./deploy/zenoh/router.json5:/etc/zenoh/router.json5:ro
    ports:
      - "7447:7447"
    healthcheck:
      # python in rndf's router image, nc in eclipse/zenoh's
      test: ["CMD-SHELL", "python -c \"import socket; socket.create_connection(('127.0.0.1', 7447), 2)\" 2>/dev/null || nc -z localhost 7447"]
      interval: 5s
      timeout: 3s
      retries: 10

  perception:
    <<: *service
    build:
      <<: *build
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
      <<: *build
      dockerfile: deploy/docker/descriptor.Dockerfile
      args:
        BASE: ${RNDF_BASE_IMAGE:-python:3.11-slim}
        TORCH_INDEX_URL: ${TORCH_INDEX_URL-https://download.pytorch.org/whl/cpu}  # empty: deploy/wheels, then PyPI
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
      <<: *build
      dockerfile: deploy/docker/solver.Dockerfile
      args:
        BASE: ${RNDF_BASE_IMAGE:-python:3.11-slim}
        TORCH_INDEX_URL: ${TORCH_INDEX_URL-https://download.pytorch.org/whl/cpu}  # empty: deploy/wheels, then PyPI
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
      <<: *build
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
      <<: *build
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
      <<: *build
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

  # the descriptor on a GPU (compose device reservation, the CUDA build of torch); start with --profile gpu
  descriptor-gpu:
    <<: *service
    profiles: ["gpu"]
    build:
      <<: *build
      dockerfile: deploy/docker/descriptor.Dockerfile
      args:
        BASE: ${RNDF_BASE_IMAGE:-python:3.11-slim}
        TORCH: cuda
    image: rndf/descriptor:0.1.0-cuda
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
