"""Process entry points of the distributed SILO service.

- `services.cli`: the `silo` console script (`silo.cli` plus `silo train --distributed`);
- `services.train`: the driver's command line (`python -m services.train ...`, `silo train
  --distributed ...`); `services.driver`: its steps (starts or joins Redis and Ray, runs the
  learner process, the rollout actors and the evaluator, and shuts everything down at the end
  or on Ctrl-C);
- `services.learner`: the learner process (Redis mirror, rate limiter, gRPC weight server,
  checkpoints, metrics, final evaluation);
- `services.actor`: `RolloutWorker`, the Ray actor that runs Algorithm 1 and inserts episodes
  into Redis;
- `services.evaluator`: `Evaluator`, the Ray actor that evaluates the latest weights on held-out
  demonstrations every `eval_every` env steps.

docs/distributed.md describes the architecture, ports, auth and failure behaviour.
"""
