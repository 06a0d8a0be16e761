# SILO, distributed, on one Docker host (docs/distributed.md).
#
#   export SILO_REDIS_PASSWORD=$(openssl rand -hex 16) SILO_GRPC_TOKEN=$(openssl rand -hex 16)
#   export GRAFANA_ADMIN_PASSWORD=$(openssl rand -hex 12)
#   docker-compose build
#   docker-compose up -d --scale actors=4     # SILO_ACTORS (rollout actors) should fit the actor nodes' CPUs
#   docker-compose logs -f learner
#
# redis: the replay (deploy/redis.conf: AOF, appendfsync always); ray-head: Ray's GCS, dashboard
# and job API (127.0.0.1:8265 on the host); actors: Ray worker nodes that host the RolloutWorker
# and Evaluator actors (scale them); learner: joins Ray as a CPU-less node and runs the driver
# (`services.train`), which runs the learner process (gRPC weights on learner:50051) and places
# the actors; prometheus (127.0.0.1:9090) scrapes every SILO endpoint from the file_sd file the
# driver keeps in the runs volume; grafana (127.0.0.1:3000) shows the provisioned dashboard.
# Only the dashboards are published on the host, and only on loopback.
#
# Demonstrations: ./data/<task>-{train,test}.h5 on the host (make data), mounted read-only.
# Runs: the `runs` volume (/runs/$SILO_RUN). A restarted learner container resumes the run.

x-silo: &silo
  image: ${SILO_IMAGE:-silo:latest}
  build:
    context: .
    dockerfile: deploy/Dockerfile
  environment: &silo-env
    SILO_REDIS_PASSWORD: ${SILO_REDIS_PASSWORD:?set SILO_REDIS_PASSWORD (e.g. openssl rand -hex 16)}
    SILO_GRPC_TOKEN: ${SILO_GRPC_TOKEN:?set SILO_GRPC_TOKEN (e.g. openssl rand -hex 16)}
    RAY_USAGE_STATS_ENABLED: "0"
  shm_size: 2gb # Ray's object store lives in /dev/shm
  volumes:
    - runs:/runs
    - ./data:/app/data:ro
  networks: [silo]

services:
  redis:
    image: redis:7.2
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
        --ray-client-server-port=10001 --disable-usage-stats --block
    ports:
      - "127.0.0.1:8265:8265" # dashboard + job API: ray job submit --address http://127.0.0.1:8265
    healthcheck:
      test: ["CMD-SHELL", "ray health-check --address ray-head:6379"]
      interval: 5s
      timeout: 10s
      retries: 30
    restart: unless-stopped

  actors:
    <<: *silo
    command:
      - sh
      - -c
      - exec ray start --address=ray-head:6379 --num-cpus=${SILO_ACTOR_NODE_CPUS:-2} --disable-usage-stats --block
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
    command:
      - sh
      - -c
      - >-
        ray start --address=ray-head:6379 --num-cpus=0 --disable-usage-stats &&
        exec python -m services.train --ray-address auto
        --redis-url redis://redis:6379/0 --host learner --metrics-host 0.0.0.0
        --actors "$$SILO_ACTORS" --task "$$SILO_TASK" --steps "$$SILO_STEPS"
        --train-demos "data/$$SILO_TASK-train.h5" --eval-demos "data/$$SILO_TASK-test.h5"
        --out "/runs/$$SILO_RUN" --auto-resume --prometheus-sd /runs/prometheus/silo.json --no-progress
    depends_on:
      redis:
        condition: service_healthy
      ray-head:
        condition: service_healthy
    stop_grace_period: 60s # the learner checkpoints on SIGTERM
    restart: on-failure

  prometheus:
    image: prom/prometheus:v2.53.0
    command:
      - --config.file=/etc/prometheus/prometheus.yml
      - --storage.tsdb.path=/prometheus
      - --web.listen-address=0.0.0.0:9090
    volumes:
      - ./deploy/prometheus.yml:/etc/prometheus/prometheus.yml:ro
      - runs:/runs:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:9090:9090"
    restart: unless-stopped
    networks: [silo]

  grafana:
    image: grafana/grafana:11.1.0
    environment:
      GF_SECURITY_ADMIN_PASSWORD: ${GRAFANA_ADMIN_PASSWORD:?set GRAFANA_ADMIN_PASSWORD}
      GF_USERS_ALLOW_SIGN_UP: "false"
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/silo.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:3000:3000"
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
