# A scenario as containers: an Eclipse Zenoh router, the world, and one `robot` service scaled
# to the scenario's robots; every fleet process a Zenoh *client* of the router (no peer mesh).
# Each robot starts with `--id auto` and claims the next free id from the world.
#
#   docker compose up --build --scale robot=3 --exit-code-from world; docker compose down
#
# The status is the world's: 0 for a completed run, non-zero for a failed one (the robots
# exit after the world). The run folder lands in ./runs/paper (summary.json, errors.csv, ...).
# Another scenario: SCENARIO=configs/column10.yaml RUN_ID=column10 ROBOTS=10, --scale robot=10.
# Without an image registry (podman, a Debian base built here): add -f docker-compose.local.yml
# (docs/containers.md). podman-compose 1.0.3 ignores --scale: it starts deploy.replicas, i.e.
# ROBOTS. On several machines: docs/multihost.md.

x-fleet: &fleet
  build:
    context: .
  image: column-fleet:0.1.0
  user: "${FLEET_UID:-1000}:${FLEET_GID:-1000}"
  volumes:
    - ${FLEET_RUNS:-./runs}:/app/runs
  restart: "no"

services:
  router:
    # zenohd of the same release as the eclipse-zenoh Python package (1.10.2).
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    expose:
      - "7447"

  world:
    <<: *fleet
    command: ["world", "${SCENARIO:-configs/paper.yaml}", "--run-id", "${RUN_ID:-paper}",
              "--out", "runs/${RUN_ID:-paper}", "--mode", "client",
              "--connect", "tcp/router:7447", "--zenoh-config", "containers/zenoh-client.json5",
              "--startup-timeout", "120"]
    depends_on:
      router:
        condition: service_started
    healthcheck:
      # Healthy once the world answers its status query through the router.
      test: ["CMD-SHELL", "fleet status --run-id ${RUN_ID:-paper} --connect tcp/router:7447 --timeout 2 > /dev/null"]
      interval: 5s
      timeout: 10s
      retries: 20
      start_period: 5s

  robot:
    <<: *fleet
    command: ["robot", "${SCENARIO:-configs/paper.yaml}", "--id", "auto",
              "--run-id", "${RUN_ID:-paper}", "--mode", "client",
              "--connect", "tcp/router:7447", "--zenoh-config", "containers/zenoh-client.json5",
              "--startup-timeout", "120"]
    deploy:
      replicas: ${ROBOTS:-3}
    depends_on:
      router:
        condition: service_started
      world:
        condition: service_healthy
