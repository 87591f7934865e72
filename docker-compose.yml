# The paper scenario (configs/paper.yaml) as containers: an Eclipse Zenoh router, the world and
# one container per robot, every fleet process a Zenoh *client* of the router (no peer mesh).
#
#   docker compose up --build --exit-code-from world
#
# The run folder lands in ./runs/paper (summary.json, errors.csv, ...). On several machines run
# the same commands by hand with --connect tcp/<router-host>:7447: see docs/multihost.md.
name: column-fleet

x-fleet: &fleet
  build: .
  image: column-fleet:0.1.0
  volumes:
    - ./runs:/app/runs
  restart: "no"

services:
  router:
    # zenohd of the same release as the eclipse-zenoh Python package (1.10.2).
    image: eclipse/zenoh:1.10.2
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    expose:
      - "7447"
    healthcheck:
      # A client fails at once if the router is not listening yet: start the fleet when it is.
      test: ["CMD-SHELL", "nc -z 127.0.0.1 7447"]
      interval: 1s
      timeout: 2s
      retries: 30
      start_period: 1s

  world:
    <<: *fleet
    command: ["world", "configs/paper.yaml", "--run-id", "paper", "--out", "runs/paper",
              "--mode", "client", "--connect", "tcp/router:7447"]
    depends_on:
      router:
        condition: service_healthy

  robot-1:
    <<: *fleet
    command: ["robot", "configs/paper.yaml", "--id", "1", "--mode", "client",
              "--connect", "tcp/router:7447", "--run-id", "paper"]
    depends_on:
      router:
        condition: service_healthy
      world:
        condition: service_started

  robot-2:
    <<: *fleet
    command: ["robot", "configs/paper.yaml", "--id", "2", "--mode", "client",
              "--connect", "tcp/router:7447", "--run-id", "paper"]
    depends_on:
      router:
        condition: service_healthy
      world:
        condition: service_started

  robot-3:
    <<: *fleet
    command: ["robot", "configs/paper.yaml", "--id", "3", "--mode", "client",
              "--connect", "tcp/router:7447", "--run-id", "paper"]
    depends_on:
      router:
        condition: service_healthy
      world:
        condition: service_started
