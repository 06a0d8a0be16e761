"""The result file of the scaling model (bench/results/scaling_model.json): raw figures, modelled.

The table for N = 1 ... 128 assumes one core per actor, one for the learner and one for Redis
(no shared term) and a 10 Gbit/s link; its hours to the target success are at the recorded runs'
gradient steps per env step (`bench/scaling/recorded.py`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict
from pathlib import Path
from typing import Any

from bench.scaling.model import LINK_BYTES_PER_S, check, crossover, hours, parts_of, predict, saturation
from bench.scaling.recorded import recorded_check, recorded_ratio, steps_to_success, success_target

ROOT = Path(__file__).resolve().parents[2]

TABLE_ACTORS = (1, 2, 4, 8, 32, 128)


def result_of(raw: dict[str, Any]) -> dict[str, Any]:
    """The result file's content: `raw` (what `measure` returns) with the parts, the predictions and the check added."""
    cfg = raw["config"]
    spi = int(cfg["updates_per_episode"])
    parts = parts_of(raw["measured"], spi)
    lineages = steps_to_success(ROOT / "results/runs/obstacle-push")
    target = success_target(lineages)
    # over a whole run, episodes end early once the policy succeeds: the recorded runs' gradient
    # steps per env step are higher than one fresh episode's, and so are the episodes per step
    ratio = recorded_ratio(ROOT / "results/runs/obstacle-push") or parts.updates_per_step
    run_avg = dataclasses.replace(parts, updates_per_step=ratio, steps_per_episode=spi / ratio)
    table = []
    for n in TABLE_ACTORS:
        p = predict(parts, n)
        avg = predict(run_avg, n)
        p["run_average"] = {"env_steps_per_s": avg["env_steps_per_s"], "bottleneck": avg["bottleneck"]}
        p["hours_to_target"] = hours(target["env_steps"], avg["env_steps_per_s"])
        alone = predict(parts, n, without=("learner",))
        p["if_the_learner_kept_up"] = {"env_steps_per_s": alone["env_steps_per_s"], "bottleneck": alone["bottleneck"]}
        table.append(p)
    return {
        **raw,
        "replay_ratio": {
            "updates_per_episode": spi,
            "steps_per_episode": parts.steps_per_episode,
            "updates_per_env_step": parts.updates_per_step,
            "limiter": "SampleToInsertRatio(samples_per_insert=updates_per_episode, min_size=warmup_episodes, "
            "error_buffer=max(1, updates_per_episode)); actors pause at max_lead = max(8, 4 N) unconsumed episodes",
            "recorded_run_updates_per_env_step": ratio,
        },
        "parts": asdict(parts)
        | {
            "learner_cpu_s_per_step": parts.learner_cpu_s_per_step,
            "redis_cpu_s_per_step": parts.redis_cpu_s_per_step,
            "link_bytes_per_step": parts.link_bytes_per_step,
        },
        "assumptions": [
            "one core per actor, one for the learner (learner_processes = 1), one for Redis (no shared term)",
            f"network: a {LINK_BYTES_PER_S * 8 / 1e9:.0f} Gbit/s link at the learner / Redis host; "
            "one weight fetch per episode, each episode sent twice (to Redis, to the learner)",
            "Redis: the measured insert rate with appendfsync always is a lower bound (more clients "
            "share each fsync); its CPU limit counts one insert and one mirror read per episode",
            "CPU seconds measured on this host (2-core VM under other load): a faster core divides every part",
            "hours to the target: at the recorded runs' gradient steps per env step (episodes shorten as the "
            "policy succeeds)",
        ],
        "success_target": target,
        "recorded_lineages": lineages,
        "predictions": table,
        "saturation": {part: saturation(parts, part) for part in ("learner", "redis", "network")},
        "crossovers": {part: crossover(parts, part) for part in ("learner", "redis", "network")},
        "crossovers_if_the_learner_kept_up": {
            part: crossover(parts, part, without=("learner",)) for part in ("redis", "network")
        },
        "gpu_learner": "not measured: no GPU machine was available for this benchmark",
        "recorded_runs_check": recorded_check(parts, ROOT / "results/runs/obstacle-push", spi),
        "check_failed": [r for r in raw["check_runs"] if "errors" in r],
        "check": check(parts, raw["check_runs"], int(raw["machine"]["cpus"]), spi, cfg.get("check_warmup_episodes", 4)),
    }
