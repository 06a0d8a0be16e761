# SILO, distributed, on one Docker host (docs/distributed.md).
#
#   export SILO_REDIS_PASSWORD=$(openssl rand -hex 16) SILO_GRPC_TOKEN=$(openssl rand -hex 16)
#   export RAY_AUTH_TOKEN=$(openssl rand -hex 32) GRAFANA_ADMIN_PASSWORD=$(openssl rand -hex 12)
#   docker-compose build
#   docker-compose up -d --scale actors=2
#   docker-compose logs -f learner            # training progress, one line every 30 s
#
# redis: the replay (deploy/redis.conf: AOF, appendfsync always); ray-head: Ray's GCS, dashboard
# and job API (127.0.0.1:8265 on the host; every Ray container and `ray job submit` need
# RAY_AUTH_TOKEN); actors: Ray worker nodes that host the RolloutWorker and Evaluator actors
# (scale them); learner: joins Ray as a CPU-less node and runs the driver (`services.train`),
# which runs the learner process (gRPC weights on learner:50051) and places the actors;
# prometheus (127.0.0.1:9090) scrapes every SILO endpoint from the file_sd file the driver keeps
# in the runs volume; grafana (127.0.0.1:3000) shows the provisioned dashboard. Only the
# dashboards are published on the host, and only on loopback.
#
# Demonstrations: ./data/<task>-{train,test}.h5 on the host (make data; SILO_DATA=dir to use
# another folder), mounted read-only. Runs: the `runs` volume (/runs/$SILO_RUN). A restarted
# learner container resumes the run; on a finished run it exits at once.
#
# Overrides (environment; defaults in brackets): SILO_BASE_IMAGE [python:3.11-slim-bookworm],
# SILO_TORCH_SPEC [torch==2.13.0], SILO_TORCH_INDEX_URL [the PyTorch CPU index],
# SILO_PIP_INDEX_URL [PyPI], SILO_BUILD_NETWORK [default], SILO_IMAGE [silo:latest],
# SILO_REDIS_IMAGE [redis:7.2], SILO_PROMETHEUS_IMAGE [prom/prometheus:v2.53.0],
# SILO_GRAFANA_IMAGE [grafana/grafana:11.1.0]; SILO_ACTORS [4], SILO_TASK [obstacle-push],
# SILO_STEPS [200000], SILO_RUN [obstacle-push], SILO_TRAIN_ARGS [none: extra `silo train` flags],
# SILO_ACTOR_NODE_CPUS [what the actor container sees], SILO_SHM_SIZE [2gb] and
# SILO_OBJECT_STORE_BYTES [1000000000: each Ray node's object store, kept below shm_size];
# host ports SILO_RAY_DASHBOARD_PORT [8265], SILO_PROMETHEUS_PORT [9090], SILO_GRAFANA_PORT [3000].

x-silo: &silo
  image: ${SILO_IMAGE:-silo:latest}
  build:
    context: .
    dockerfile: deploy/Dockerfile
    network: ${SILO_BUILD_NETWORK:-default}
    args:
      BASE_IMAGE: ${SILO_BASE_IMAGE:-python:3.11-slim-bookworm}
      TORCH_SPEC: ${SILO_TORCH_SPEC:-torch==2.13.0}
      TORCH_INDEX_URL: ${SILO_TORCH_INDEX_URL:-https://download.pytorch.org/whl/cpu}
      PIP_INDEX_URL: ${SILO_PIP_INDEX_URL:-https://pypi.org/simple}
  environment: &silo-env
    SILO_REDIS_PASSWORD: ${SILO_REDIS_PASSWORD:?set SILO_REDIS_PASSWORD (e.g. openssl rand -hex 16)}
    SILO_GRPC_TOKEN: ${SILO_GRPC_TOKEN:?set SILO_GRPC_TOKEN (e.g. openssl rand -hex 16)}
    RAY_AUTH_TOKEN: ${RAY_AUTH_TOKEN:?set RAY_AUTH_TOKEN (e.g. openssl rand -hex 32); ray job submit needs it too}
    SILO_OBJECT_STORE_BYTES: ${SILO_OBJECT_STORE_BYTES:-1000000000}
    RAY_USAGE_STATS_ENABLED: "0"
  # Ray's object store lives in /dev/shm; each node's store (SILO_OBJECT_STORE_BYTES) stays below it
  shm_size: ${SILO_SHM_SIZE:-2gb}
  volumes:
    - runs:/runs
    - ${SILO_DATA:-./data}:/app/data:ro
  networks: [silo]

services:
  redis:
    image: ${SILO_REDIS_IMAGE:-redis:7.2}
    command:
      - sh
      - -c
      - exec redis-server /usr/local/etc/redis/redis.conf --requirepass "$$SILO_REDIS_PASSWORD"
    environment:
      SILO_REDIS_PASSWORD: ${SILO_REDIS_PASSWORD:?set SILO_REDIS_PASSWORD}
    volumes:
      - ./deploy/redis.conf:/usr/local/etc/redis/redis.conf:ro
      - redis-data:/data
    stop_grace_period: 30s # time for the clean AOF flush before SIGKILL
    healthcheck:
      test: ["CMD-SHELL", "REDISCLI_AUTH=\"$$SILO_REDIS_PASSWORD\" redis-cli ping | grep -q PONG"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped
    networks: [silo]
    # no `ports:`: reachable only on the compose network

  ray-head:
    <<: *silo
    command:
      - sh
      - -c
      - >-
        exec ray start --head --port=6379 --num-cpus=0 --dashboard-host=0.0.0.0 --dashboard-port=8265
        --ray-client-server-port=10001 --object-store-memory="$$SILO_OBJECT_STORE_BYTES"
        --disable-usage-stats --block
    ports:
      # dashboard + job API: RAY_AUTH_TOKEN=... ray job submit --address http://127.0.0.1:8265 -- ...
      - "127.0.0.1:${SILO_RAY_DASHBOARD_PORT:-8265}:8265"
    healthcheck:
      test: ["CMD-SHELL", "ray health-check --address ray-head:6379"]
      interval: 10s
      timeout: 30s # a busy host answers slowly; `up` waits for healthy before the others start
      retries: 30
      start_period: 60s
    restart: unless-stopped

  actors:
    <<: *silo
    environment:
      <<: *silo-env
      SILO_ACTOR_NODE_CPUS: ${SILO_ACTOR_NODE_CPUS:-}
    # Ray CPUs per actor container: SILO_ACTOR_NODE_CPUS, else the CPUs the container sees
    command:
      - sh
      - -c
      - >-
        exec ray start --address=ray-head:6379 $${SILO_ACTOR_NODE_CPUS:+--num-cpus=$$SILO_ACTOR_NODE_CPUS}
        --object-store-memory="$$SILO_OBJECT_STORE_BYTES" --disable-usage-stats --block
    depends_on:
      ray-head:
        condition: service_healthy
    restart: unless-stopped

  learner:
    <<: *silo
    hostname: learner
    environment:
      <<: *silo-env
      SILO_ACTORS: ${SILO_ACTORS:-4}
      SILO_TASK: ${SILO_TASK:-obstacle-push}
      SILO_STEPS: ${SILO_STEPS:-200000}
      SILO_RUN: ${SILO_RUN:-obstacle-push}
      SILO_TRAIN_ARGS: ${SILO_TRAIN_ARGS:-}
    command:
      - sh
      - -c
      - >-
        ray start --address=ray-head:6379 --num-cpus=0 --object-store-memory="$$SILO_OBJECT_STORE_BYTES"
        --disable-usage-stats &&
        exec python -m services.train --ray-address auto
        --redis-url redis://redis:6379/0 --host learner --metrics-host 0.0.0.0
        --actors "$$SILO_ACTORS" --task "$$SILO_TASK" --steps "$$SILO_STEPS"
        --train-demos "data/$$SILO_TASK-train.h5" --eval-demos "data/$$SILO_TASK-test.h5"
        --out "/runs/$$SILO_RUN" --auto-resume --prometheus-sd /runs/prometheus/silo.json --no-progress
        $$SILO_TRAIN_ARGS
    depends_on:
      redis:
        condition: service_healthy
      ray-head:
        condition: service_healthy
    stop_grace_period: 60s # the learner checkpoints on SIGTERM
    # a crash (non-zero exit, OOM kill) is restarted by Docker; `docker stop` / `docker kill` are
    # not (Docker never restarts a container it was asked to stop): `docker-compose up -d` resumes it
    restart: on-failure

  prometheus:
    image: ${SILO_PROMETHEUS_IMAGE:-prom/prometheus:v2.53.0}
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --web.listen-address=0.0.0.0:9090
    volumes:
      - ./deploy/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - runs:/runs:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:${SILO_PROMETHEUS_PORT:-9090}:9090"
    restart: unless-stopped
    networks: [silo]

  grafana:
    image: ${SILO_GRAFANA_IMAGE:-grafana/grafana:11.1.0}
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:?set GRAFANA_ADMIN_PASSWORD}
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/silo.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:${SILO_GRAFANA_PORT:-3000}:3000"
    depends_on: [prometheus]
    restart: unless-stopped
    networks: [silo]

volumes:
  redis-data:
  runs:
  prometheus-data:
  grafana-data:

networks:
  silo:
