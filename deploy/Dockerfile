# The SILO image: the library, the services, Ray and the generated gRPC code (docs/distributed.md).
#
#   docker build -f deploy/Dockerfile -t silo:latest .
#
# One image for every SILO container of docker-compose.yml (ray-head, learner, actors) and for
# KubeRay (deploy/kuberay/rayjob.yaml). CPU-only torch; MuJoCo renders nothing (MUJOCO_GL=egl is
# only set so that an accidental render does not need an X server).
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl \
    RAY_USAGE_STATS_ENABLED=0

# libegl1 / libgl1 / libglib2.0-0: what mujoco and robosuite load at import time; tini: PID 1 that
# forwards SIGTERM (docker stop) so the learner can checkpoint and Redis can flush its AOF.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libegl1 libgl1 libglib2.0-0 tini \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /app
# Dependencies first (cached while only the source changes): the CPU wheel of torch, then the
# project's pinned requirements from pyproject.toml (installed with an empty package).
RUN pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
COPY pyproject.toml README.md ./
RUN mkdir -p silo services && touch silo/__init__.py services/__init__.py \
    && pip install ".[dev]" \
    && pip uninstall -y silo

COPY proto ./proto
COPY scripts ./scripts
COPY silo ./silo
COPY services ./services
RUN python scripts/gen_proto.py && pip install --no-deps . && python -c "import silo._proto.silo.v1.weights_pb2"

RUN useradd --create-home --uid 1000 silo && mkdir -p /runs /app/data && chown silo:silo /runs /app/data
USER silo
VOLUME ["/runs"]

# 50051 weights (gRPC), 9100 learner / 9101 replay / 9102 evaluator / 9110+ actor metrics,
# 6379 + 8265 + 10001 Ray head (GCS, dashboard and job API, client).
EXPOSE 50051 9100 9101 9102 9110 8265 6379 10001
ENTRYPOINT ["/usr/bin/tini", "--"]
CMD ["python", "-m", "services.train", "--help"]
