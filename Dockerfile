# The project image: the `fleet` command (world, robot, router, run, ...) and the scenarios.
#   docker build -t column-fleet .
#   docker run --rm column-fleet check configs/paper.yaml
# docker-compose.yml runs the world and one container per robot from this image, all of them
# Zenoh clients of an eclipse/zenoh router (see docs/multihost.md).
FROM python:3.11-slim

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

WORKDIR /app

# The whole project (see .dockerignore): the packages, pyproject.toml, README.md (the package's
# readme) and configs/, which the commands name by relative path (configs/paper.yaml).
COPY . /app
RUN pip install . && fleet --help > /dev/null

# Run folders: mount a host directory here (docker-compose.yml mounts ./runs).
VOLUME ["/app/runs"]

ENTRYPOINT ["fleet"]
CMD ["--help"]
