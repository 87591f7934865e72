# The project image: the `fleet` command (world, robot, router, run, ...) and the scenarios.
#   docker build -t column-fleet .
#   docker run --rm column-fleet check configs/paper.yaml
# Without a registry (docs/containers.md): a Debian base made by .ci/containers-setup and the
# dependencies as wheels from the host:
#   podman build --build-arg BASE=localhost/column-fleet-base:bookworm \
#     --build-arg PIP_OPTIONS="--no-index --find-links /wheelhouse" -t column-fleet .
ARG BASE=python:3.11-slim
FROM ${BASE}

# Extra pip options, e.g. "--no-index --find-links /wheelhouse" (wheelhouse/ of the context).
ARG PIP_OPTIONS=""

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg \
    PATH=/opt/venv/bin:$PATH

# A venv: Debian's python3 refuses pip installs into the system (PEP 668), python:slim's not.
RUN python3 -m venv /opt/venv && useradd --create-home --uid 1000 fleet

WORKDIR /app

# The dependency layer, from pyproject.toml alone: a change to the source does not reinstall
# the dependencies. wheelhouse/ holds only a README unless .ci/containers-setup filled it.
COPY pyproject.toml /app/
COPY wheelhouse /wheelhouse
RUN python3 -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb')); \
print('\n'.join(p['project']['dependencies'] + p['build-system']['requires']))" \
        > /tmp/requirements.txt \
    && pip install ${PIP_OPTIONS} -r /tmp/requirements.txt

# The project itself: the packages, README.md (the package's readme) and configs/, which the
# commands name by relative path (configs/paper.yaml).
COPY README.md /app/
COPY fleet /app/fleet
COPY robots /app/robots
COPY sim_world /app/sim_world
COPY configs /app/configs
COPY containers/zenoh-client.json5 /app/containers/
RUN pip install ${PIP_OPTIONS} --no-deps --no-build-isolation . \
    && rm -rf /wheelhouse build ./*.egg-info \
    && mkdir -p /app/runs && chown fleet:fleet /app/runs \
    && fleet --help > /dev/null

USER fleet
# Run folders: mount a host directory here (docker-compose.yml mounts ./runs).
VOLUME ["/app/runs"]

ENTRYPOINT ["fleet"]
CMD ["--help"]
