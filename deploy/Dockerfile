# One image for every edgefleet role (certs, edge, robot, demo): `docker compose up` builds it.
# Build from the repository root: docker build -f deploy/Dockerfile -t edgefleet .
# No secrets go into the image: certificates and passwords are made at run time by `edgefleet certs`
# into the compose file's `certs` volume.
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    RERUN_ANALYTICS=0

WORKDIR /app

# torch first, from the CPU-only index: the default index would pull a multi-GB CUDA build. Its range is
# the one pyproject.toml holds (design.md).
RUN pip install --index-url https://download.pytorch.org/whl/cpu 'torch>=2.4,<2.14'

COPY pyproject.toml README.md ./
COPY shared ./shared
COPY robot_agent ./robot_agent
COPY edge_server ./edge_server
COPY edgefleet ./edgefleet
COPY benchmarks ./benchmarks
COPY scenarios ./scenarios
COPY deploy ./deploy
# the robot's compiled kernels are built into numba's cache here, so a container's robots start warm
RUN pip install . && python -c "import edgefleet.cli, zenoh, cryptography; from robot_agent import kernels; kernels.warm_up()"

# An unprivileged user; /certs is where the compose file mounts the credentials volume.
RUN useradd --create-home --uid 1000 edgefleet && mkdir /certs && chown edgefleet:edgefleet /certs
USER edgefleet

ENTRYPOINT ["edgefleet"]
CMD ["--help"]
