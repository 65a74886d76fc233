# The secure variant: the router with user/password authentication and access control
# (deploy/zenoh/secure/router.json5: only the solver serves rndf/solver/** and publishes
# rndf/place_pose, services serve their own keys, clients only ask and listen, anyone else is
# refused). Every process logs in with its own user; passwords come from compose secrets.
#   docker compose -f docker-compose.yml -f docker-compose.secure.yml up
# Replace deploy/zenoh/secure/credentials.txt and deploy/zenoh/secure/passwords/* in deployment.
# For TLS, add a tls/ listen endpoint and certificates to the router config (docs/DEPLOY.md).
x-login: &login
  RNDF_ZENOH_CONNECT: tcp/router:7447

services:
  router:
    command: ["-c", "/etc/zenoh/secure/router.json5"]
    volumes:
      - ./deploy/zenoh/secure:/etc/zenoh/secure:ro
    working_dir: /etc/zenoh/secure  # the router finds credentials.txt next to its config

  perception:
    environment: { <<: *login, RNDF_ZENOH_USER: perception, RNDF_ZENOH_PASSWORD_FILE: /run/secrets/perception }
    secrets: [perception]
  descriptor:
    environment: { <<: *login, RNDF_ZENOH_USER: descriptor, RNDF_ZENOH_PASSWORD_FILE: /run/secrets/descriptor }
    secrets: [descriptor]
  descriptor-gpu:
    environment: { <<: *login, RNDF_ZENOH_USER: descriptor, RNDF_ZENOH_PASSWORD_FILE: /run/secrets/descriptor }
    secrets: [descriptor]
  solver:
    environment: { <<: *login, RNDF_ZENOH_USER: solver, RNDF_ZENOH_PASSWORD_FILE: /run/secrets/solver }
    secrets: [solver]
  grasp:
    environment: { <<: *login, RNDF_ZENOH_USER: grasp, RNDF_ZENOH_PASSWORD_FILE: /run/secrets/grasp }
    secrets: [grasp]
  planner:
    environment: { <<: *login, RNDF_ZENOH_USER: planner, RNDF_ZENOH_PASSWORD_FILE: /run/secrets/planner }
    secrets: [planner]
  sim:
    environment: { <<: *login, RNDF_ZENOH_USER: sim, RNDF_ZENOH_PASSWORD_FILE: /run/secrets/sim }
    secrets: [sim]

secrets:
  perception: { file: ./deploy/zenoh/secure/passwords/perception }
  descriptor: { file: ./deploy/zenoh/secure/passwords/descriptor }
  solver: { file: ./deploy/zenoh/secure/passwords/solver }
  grasp: { file: ./deploy/zenoh/secure/passwords/grasp }
  planner: { file: ./deploy/zenoh/secure/passwords/planner }
  sim: { file: ./deploy/zenoh/secure/passwords/sim }
