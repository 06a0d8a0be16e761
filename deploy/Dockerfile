# The SILO image: the library, the services, Ray and the generated gRPC code (docs/distributed.md).
#
#   docker build -f deploy/Dockerfile -t silo:latest .
#
# One image for every SILO container of docker-compose.yml (ray-head, learner, actors) and for
# KubeRay (deploy/kuberay/rayjob.yaml). The package is installed into /opt/venv (on PATH), so
# `python -m services.train`, `silo` and Ray jobs run it from any directory. CPU-only torch; MuJoCo
# renders nothing (MUJOCO_GL=egl is only set so that an accidental render needs no X server).
#
# Two stages: `build` has the compiler and headers (evdev, a robosuite dependency, has no wheel on
# PyPI and is compiled against the kernel's input headers) and grpcio-tools (generates the gRPC
# code); the runtime stage copies only the finished /opt/venv and the package's wheel onto a fresh
# base.
#
# Build arguments (air-gapped or mirrored builds need no edit of this file):
#   BASE_IMAGE       python:3.11-slim-bookworm, or any Debian bookworm image with python3 (3.11),
#                    its venv module, its C headers and `python` on PATH
#   TORCH_SPEC       what `pip install` gets for torch: torch==2.13.0, or a wheel copied into
#                    deploy/wheels/ (the build sees it as /wheels/<file>.whl)
#   TORCH_INDEX_URL  index for TORCH_SPEC and its dependencies (the public CPU-only index)
#   PIP_INDEX_URL    index for everything else (PyPI)
# and deploy/certs/*.crt: extra CA certificates the build stage trusts (a TLS-intercepting proxy's);
# they stay out of the runtime image.
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS build
ARG TORCH_SPEC=torch==2.13.0
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
ARG PIP_INDEX_URL=https://pypi.org/simple
ENV PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_CERT=/etc/ssl/certs/ca-certificates.crt \
    PATH=/opt/venv/bin:$PATH

COPY deploy/certs/ /certs/
RUN apt-get update \
    && apt-get install -y --no-install-recommends gcc libc6-dev linux-libc-dev ca-certificates \
    && rm -rf /var/lib/apt/lists/* \
    && if ls /certs/*.crt >/dev/null 2>&1; then cp /certs/*.crt /usr/local/share/ca-certificates/ && update-ca-certificates; fi
RUN python -m venv /opt/venv && python -m venv /opt/tools

# Dependencies first (cached while only the source changes): torch, then the project's pinned
# requirements from pyproject.toml (installed with an empty package, then the package removed).
COPY deploy/wheels/ /wheels/
RUN pip install --index-url "$TORCH_INDEX_URL" "$TORCH_SPEC"
WORKDIR /src
COPY pyproject.toml README.md ./
RUN mkdir -p silo services && touch silo/__init__.py services/__init__.py \
    && pip install --index-url "$PIP_INDEX_URL" . \
    && pip uninstall -y silo
RUN /opt/tools/bin/pip install --index-url "$PIP_INDEX_URL" grpcio-tools==1.86.0

COPY proto ./proto
COPY scripts/gen_proto.py ./scripts/
COPY silo ./silo
COPY services ./services
RUN /opt/tools/bin/python scripts/gen_proto.py --force \
    && pip wheel --no-deps --index-url "$PIP_INDEX_URL" --wheel-dir /dist .

FROM ${BASE_IMAGE} AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl \
    RAY_USAGE_STATS_ENABLED=0 \
    PATH=/opt/venv/bin:$PATH

# libegl1 / libgl1 / libglib2.0-0: what mujoco and robosuite load at import time; tini: PID 1 that
# forwards SIGTERM (docker stop) so the learner can checkpoint.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libglib2.0-0 tini \
    && rm -rf /var/lib/apt/lists/*
# the dependencies (one layer, cached while pyproject.toml is unchanged), then the package itself
COPY --from=build /opt/venv /opt/venv
COPY --from=build /dist /tmp/dist
RUN pip install --no-deps /tmp/dist/*.whl && rm -rf /tmp/dist \
    && cd / && python -c "import silo._proto.silo.v1.weights_pb2, services.train, services.learner"
# robosuite JIT-compiles its controller maths with numba on first use (minutes on a busy host,
# again in every new actor process when the cache cannot be written): compile it here, into a
# cache every user may read and extend.
ENV NUMBA_CACHE_DIR=/opt/numba-cache
RUN mkdir -p "$NUMBA_CACHE_DIR" && cd / \
    && python -c "from silo.envs import make_task; e = make_task('obstacle-push'); e.reset(seed=0); [e.step(e.action_space.sample()) for _ in range(3)]" \
    && chmod -R a+rwX "$NUMBA_CACHE_DIR"

# /app/data: the demonstrations (mounted read-only); /runs: run folders (a volume).
RUN useradd --create-home --uid 1000 silo && mkdir -p /runs /app/data && chown silo:silo /runs /app/data
WORKDIR /app
USER silo
VOLUME ["/runs"]

# 50051 weights (gRPC), 9100 learner / 9101 replay / 9102 evaluator / 9110+ actor metrics,
# 6379 + 8265 + 10001 Ray head (GCS, dashboard and job API, client).
EXPOSE 50051 9100 9101 9102 9110 8265 6379 10001
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["python", "-m", "services.train", "--help"]
