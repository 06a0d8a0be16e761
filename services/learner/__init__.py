"""The distributed learner: Redis mirror -> rate-limited gradient steps -> gRPC weights.

    python -m services.learner --out runs/x --redis-url redis://127.0.0.1:6379/0 [config flags]

Its config is the run folder's `config.json` (written by the driver; with a checkpoint, the
checkpoint's config with the `RESUME_FIELDS` of `config.json` and of the config flags given:
`silo.flags.run_folder_config`); the config flags apply on top when started by hand. Parts:
`feed` (episodes in), `training` (the rate-limited steps), `publishing` (weights out),
`checkpointing`, `reporting` (pure functions of the counters) written by `outputs`, `options`
(how it connects) and `cli`. The package imports none of them: the driver reads `options`
before the generated gRPC code exists (`services.driver.project.ensure_generated_code`).

One process (`Learner.run`, `services.learner.learner`), the counterpart of `silo.train.train`'s
loop with the actor and the replay moved out:

1. `RedisReplayMirror.sync` adds new episodes from the Redis stream to the agent's in-memory
   replays; its `on_episode` calls `SiloAgent.note_episode` (normalisers, counters, epsilon) and
   `SampleToInsertRatio.record_insert`. The mirror reads only as many episodes as the limiter
   admits (`insert_allowance`); the rest wait in Redis.
2. As many single gradient steps (`SiloAgent.update(1)`) as the limiter allows
   (`sample_allowance`), `record_sample` after each. With samples_per_insert =
   `updates_per_episode`, min_size = `warmup_episodes` and the default error buffer
   max(1, updates_per_episode), after E >= warmup episodes the learner has done exactly
   `updates_per_episode * (E - warmup + 1)` gradient steps, as the local runner.
3. `WeightPublisher.publish` of `inference_weights()` + the `control.*` exploration tensors
   (`silo.distributed.runtime`): at start, every `publish_every` gradient steps (default
   `updates_per_episode`) and when random-action exploration ends.
4. Every `checkpoint_every` env steps or `checkpoint_every_s` wall seconds (whichever comes
   first), at start and at the end: a checkpoint without the replay, written atomically
   (`silo.distributed.learner_checkpoint`).
5. Training stops once the mirrored episodes reach `cfg.steps` env steps (and the steps they
   allow are done); the learner then sets `p:ctl:stop`, evaluates on every held-out
   demonstration (as `silo.train`), writes `final_eval.json`, a last checkpoint, and exits 0.

Restart: when `<out>/checkpoint` exists the learner resumes: weights, optimisers, counters,
RNGs and limiter counts come from the checkpoint; the replays are rebuilt from Redis with the
episodes up to the checkpoint's mirror position (their counters and normalisers are already in
the checkpoint, so only the replays are refilled); then the episodes up to the previous life's
reported mirror position (`consumed_n` in `p:ctl:learner`) are counted as new, so the env-step
and episode counters never go below what was reported, and mirroring continues from there. What
the crash loses: the gradient steps since the checkpoint (redone on the same data); no episode.
Each resume appends a line to `<out>/resume.jsonl` (replay sizes at checkpoint vs rebuilt).

Outputs in `<out>`: `metrics.csv` (one row per evaluation: the evaluator's, then the final one;
`wall_s` and `steps_per_s` are this learner process's, and blank for an evaluation of weights
from before it resumed),
`tb/` (TensorBoard), `checkpoint/`, `final_eval.json`, `learner_summary.json` (throughput of the
last learner process: env steps/s and updates/s from its first new episode to the end of
training), `learner.pid`, `resume.jsonl`.
Prometheus (`silo_*` on `--metrics-port`): `learner_*` (env steps, episodes, updates,
updates_per_s, episodes_per_s, replay sizes, epsilon, weights version, mirror lag, policy lag),
`low_*` / `meta_*` (losses, Q values, alpha, entropy), `limiter_*` (inserts, samples, diff,
allowances, seconds waiting for episodes, times an insert was held back), `mirror_*` (synced,
corrupt, rejected, missing, missed), `eval_*`, histograms `learner_update_seconds`,
`learner_sync_seconds`.

Exit codes: 0 finished; 2 bad configuration; 130 / 143 stopped by SIGINT / SIGTERM (after a
checkpoint).
"""
