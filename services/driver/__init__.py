"""The distributed driver: one run's Redis, Ray, learner process, actors and shutdown.

`services.driver.run.run_distributed` wires these steps, each in a module named for it:

- `options`: `DistributedOptions` (how the run is deployed) and its flags;
- `run_folder`: the run folder checked and its `config.json` written for every process;
- `project`: the checkout's root and generated gRPC code;
- `ray_cluster`: a local Ray or the cluster joined (keeping the driver's SIGTERM handler);
- `local_redis`: the private redis-server in `<out>/redis`;
- `ports`: the port plan;
- `learner_process`: the learner child process (start, readiness, stop);
- `fleet`: the rollout workers and the evaluator (Ray actors) and their `run()` calls;
- `supervisor`: the watch until the learner finishes (learner restarts, resubmits, targets, progress);
- `prometheus_sd`: the Prometheus file_sd targets;
- `summary`: the run's summary and `run.json`;
- `shutdown`: what the run started, stopped in order;
- `signals`: SIGTERM / SIGINT as KeyboardInterrupt.
"""
