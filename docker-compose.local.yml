# For a machine without an image registry (docs/containers.md): the project image from the
# Debian base that `.ci/containers-setup` builds and the wheels it downloads on the host, and
# the router as `fleet router` from that image instead of eclipse/zenoh. The same fleet starts.
#
#   .ci/containers-setup
#   podman-compose -f docker-compose.yml -f docker-compose.local.yml up --exit-code-from world

x-local-build: &local-build
  build:
    context: .
    args:
      BASE: localhost/column-fleet-base:bookworm
      PIP_OPTIONS: --no-index --find-links /wheelhouse

services:
  router:
    <<: *local-build
    image: column-fleet:0.1.0
    # `fleet router` takes zenohd's arguments as docker-compose.yml gives them.
    entrypoint: ["fleet", "router"]
  world:
    <<: *local-build
  robot:
    <<: *local-build
