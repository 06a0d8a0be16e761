# silo: `make demo` and `make test` are the two commands a new user runs (both run setup first).
PY      ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup system-deps compose-deps test chaos compose-test lint demo demo-distributed data bench docs table1 ablations clean

setup: system-deps $(STAMP)
	$(BIN)/python scripts/gen_proto.py

# System packages the tests and services need (Debian); installed only when missing:
# redis-server (replay service tests), docker-compose (validates docker-compose.yml) and docker.io
# (the engine `make compose-test` runs the stack on).
system-deps:
	@missing=""; \
	command -v redis-server >/dev/null 2>&1 || missing="$$missing redis-server"; \
	command -v docker-compose >/dev/null 2>&1 || missing="$$missing docker-compose"; \
	command -v dockerd >/dev/null 2>&1 || missing="$$missing docker.io"; \
	if [ -n "$$missing" ]; then \
	  echo "installing$$missing (apt-get)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; fi

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

# The full train and test splits of every task (`make demo` makes only what it shows).
data: setup
	$(BIN)/silo demos generate --task obstacle-push --split train --out data/obstacle-push-train.h5
	$(BIN)/silo demos generate --task obstacle-push --split test --out data/obstacle-push-test.h5
	$(BIN)/silo demos generate --task pick-and-place --split train --out data/pick-and-place-train.h5
	$(BIN)/silo demos generate --task pick-and-place --split test --out data/pick-and-place-test.h5
	$(BIN)/silo demos generate --task furniture-assembly --split train --out data/furniture-assembly-train.h5
	$(BIN)/silo demos generate --task furniture-assembly --split test --out data/furniture-assembly-test.h5
	$(BIN)/silo demos generate --task obstacle-push-real --split train --out data/obstacle-push-real-train.h5
	$(BIN)/silo demos generate --task obstacle-push-real --split test --out data/obstacle-push-real-test.h5

# The released policies on the first held-out demonstrations, then a short distributed run.
demo: setup
	$(BIN)/python -m silo.demo_main

# A longer distributed run than `make demo`'s (2 actors, 20K env steps).
demo-distributed: setup
	$(BIN)/python -m services.train --task obstacle-push --steps 20000 --actors 2 --out runs/push-distributed

test: setup
	$(BIN)/python -m pytest -q

# A distributed run whose redis-server, actors, learner, evaluator and meta worker are each killed
# (SIGKILL) 3 times at random moments; checks from Redis that nothing acknowledged is lost (tests/chaos.py).
chaos: setup
	$(BIN)/python -m tests.chaos --seed $${SEED:-0} --rounds 3

# debootstrap: the compose test builds its stand-in base, redis and prometheus images with it.
compose-deps: system-deps
	@command -v debootstrap >/dev/null 2>&1 || { echo "installing debootstrap (apt-get)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq debootstrap >/dev/null; }

# docker-compose.yml end to end on a real Docker engine, offline (tests/compose/compose_e2e.py;
# needs root). 20-50 min on a busy 2-core host (docs/distributed.md), so not part of `make test`
# or .ci/run.
compose-test: setup compose-deps
	$(BIN)/python tests/compose/compose_e2e.py

lint: setup
	$(BIN)/ruff check silo services tests bench
	$(BIN)/ruff format --check silo services tests bench
	$(BIN)/mypy

bench: setup
	$(BIN)/python bench/env_speed.py
	$(BIN)/python bench/furniture_speed.py
	$(BIN)/python bench/learner_speed.py
	$(BIN)/python bench/train_speed.py
	$(BIN)/python bench/adam_fused.py
	$(BIN)/python bench/grpc_latency.py
	$(BIN)/python bench/replay_insert.py
	$(BIN)/python bench/distributed_speed.py
	$(BIN)/python bench/actor_memory.py
	$(BIN)/python bench/scaling_model.py

# The generated docs: docs/runs.md (results/**/info.json), docs/performance.md (bench/results),
# Table 1 in docs/results.md (results/runs). `make bench` refreshes bench/results first.
docs: setup
	$(BIN)/python scripts/runs_table.py
	$(BIN)/python scripts/perf_table.py
	$(BIN)/python scripts/make_results.py
	$(BIN)/python scripts/time_to_policy.py

# Every cell of Table 1 / of the paper's ablations (silo/experiments/plans.py), then Table 1 in
# docs/results.md: recorded cells are skipped, checkpointed ones resumed, so it can be stopped and
# run again (docs/usage.md, "Sweeps"). ARGS passes options: make table1 ARGS="--parallel 2 --seeds 0".
table1: setup
	$(BIN)/silo experiments table1 $(ARGS); status=$$?; $(BIN)/python scripts/make_results.py --table1-trajectories; exit $$status

ablations: setup
	$(BIN)/silo experiments ablations $(ARGS); status=$$?; $(BIN)/python scripts/make_results.py; exit $$status

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache
