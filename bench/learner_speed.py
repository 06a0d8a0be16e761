"""Learner speed: gradient steps/s of the real SILO update against a bare SAC update.

real = sample from the episode replay with HER relabeling + one SAC step + one meta double-DQN
step (what `SiloAgent.update` does per gradient step); bare = one SAC step on a pre-made
random batch of the same shapes (no sampling, no HER, no meta). Both run in this process,
interleaved over several rounds, one torch thread; the figure that matters is the ratio
real / bare (target >= 0.8). Also measured, to show where the rest goes: the SAC step on sampled
batches (sampling + HER cost) and a bare SAC step plus a bare meta double-DQN step on pre-made
batches (the meta's own cost; the paper updates both networks 50 times per rollout).
Then the same real update with `learner_threads = 2` (the meta step on a second thread beside the
SAC step; the same numbers), and with `learner_processes = 2` (each call's meta steps in a child
process beside the SAC steps, `silo.meta_worker`; the same numbers), against the bare SAC step on
one thread and on two torch threads (the fair baseline for a learner given two cores). The
process figures are measured both per gradient step (`update(1)`, what the distributed learner
calls, one round trip per step) and per rollout (`update(50)`, the paper's schedule that
`silo train` runs).
Last, the matrix-multiply FLOPs of one SAC step and one meta step (counted by torch's
`FlopCounterMode`, forward and backward): at these sizes most of both steps is matmul, so
sac / (sac + meta) is the ratio the real update could reach if it ran its matmuls as fast as the
bare SAC step does and everything else were free (a ceiling for the one-thread ratio).
Writes bench/results/learner_speed.json.

    python bench/learner_speed.py [--updates 300] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.replay import LowBatch, LowEpisode, MetaTransition

OBS, ACT, T, W = 21, 2, 50, 5


def filled_agent(episodes: int = 200, learner_threads: int = 1, learner_processes: int = 1) -> SiloAgent:
    cfg = TrainConfig(
        meta="learned", updates_per_episode=1, learner_threads=learner_threads, learner_processes=learner_processes
    )
    agent = SiloAgent(cfg, OBS, ACT, T)
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        obs = rng.normal(size=(T + 1, OBS)).astype(np.float32)
        ag = obs[:, :3] * 0.05
        ep = LowEpisode(
            obs=obs, achieved=ag, goals=ag[1:] + 0.01, actions=rng.uniform(-1, 1, (T, ACT)).astype(np.float32)
        )
        agent.low_replay.add(ep)
        agent.low.observe(ep)
        for _ in range(5):
            c = rng.normal(size=(W, 3)).astype(np.float32)
            m = np.ones(W, np.float32)
            agent.meta_replay.add(MetaTransition(obs[0], c, m, int(rng.integers(W)), 1.0, obs[1], c, m, False))
    return agent


def rate(fn, n: int) -> float:
    start = time.perf_counter()
    for _ in range(n):
        fn()
    return n / (time.perf_counter() - start)


def matmul_flops(fn: Callable[[], object]) -> int:
    """Matrix-multiply FLOPs of one call of `fn` (forward and backward), counted by torch."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default="bench/results/learner_speed.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    agent = filled_agent()
    rng = np.random.default_rng(1)
    b = agent.low_replay.sample(256, 0.8, rng)
    bare_batch = LowBatch(
        *(
            np.random.default_rng(2).normal(size=x.shape).astype(np.float32)
            for x in (b.obs, b.goals, b.actions, b.rewards, b.next_obs, b.dones)
        )
    )
    bare_batch = LowBatch(
        bare_batch.obs,
        bare_batch.goals,
        np.tanh(bare_batch.actions),
        -np.abs(bare_batch.rewards),
        bare_batch.next_obs,
        (bare_batch.dones > 1).astype(np.float32),
    )
    meta_batch = agent.meta_replay.sample(256, rng)

    def bare_both() -> None:
        agent.low.update(bare_batch)
        agent.learned_meta.update(meta_batch)

    threaded = filled_agent(learner_threads=2)
    two_proc = filled_agent(learner_processes=2)

    def bare_two_torch_threads() -> float:
        torch.set_num_threads(2)
        try:
            return rate(lambda: agent.low.update(bare_batch), args.updates)
        finally:
            torch.set_num_threads(1)

    real_rates, bare_rates, sac_only_rates, both_rates, thr_rates, bare2_rates = [], [], [], [], [], []
    proc1_rates, proc50_rates = [], []
    rate(lambda: agent.update(1), 20)  # warm up
    rate(lambda: threaded.update(1), 20)
    rate(lambda: two_proc.update(1), 20)  # also starts the worker
    phases = max(1, args.updates // 50)
    for _ in range(args.rounds):
        proc1_rates.append(rate(lambda: two_proc.update(1), args.updates))
        proc50_rates.append(50 * rate(lambda: two_proc.update(50), phases))
        real_rates.append(rate(lambda: agent.update(1), args.updates))
        bare_rates.append(rate(lambda: agent.low.update(bare_batch), args.updates))
        sac_only_rates.append(rate(lambda: agent.low.update(agent.low_replay.sample(256, 0.8, rng)), args.updates))
        both_rates.append(rate(bare_both, args.updates))
        thr_rates.append(rate(lambda: threaded.update(1), args.updates))
        bare2_rates.append(bare_two_torch_threads())
    med = statistics.median
    real, bare, sac_sampled, both = (med(x) for x in (real_rates, bare_rates, sac_only_rates, both_rates))
    thr, bare2 = med(thr_rates), med(bare2_rates)
    proc1, proc50 = med(proc1_rates), med(proc50_rates)
    two_proc.close()
    sac_flops = matmul_flops(lambda: agent.low.update(bare_batch))
    meta_flops = matmul_flops(lambda: agent.learned_meta.update(meta_batch))
    ceiling = sac_flops / (sac_flops + meta_flops)
    live = (meta_batch["next_mask"].sum(-1) > 0) & (meta_batch["done"] == 0)  # rows whose next window is evaluated
    result = {
        "real_updates_per_s": round(real, 1),
        "bare_sac_updates_per_s": round(bare, 1),
        "sampled_sac_updates_per_s": round(sac_sampled, 1),
        "ratio_real_over_bare": round(real / bare, 3),
        "ratio_sampled_sac_over_bare": round(sac_sampled / bare, 3),
        "bare_sac_plus_meta_updates_per_s": round(both, 1),
        "ratio_real_over_bare_sac_plus_meta": round(real / both, 3),
        "real_learner_threads_2_updates_per_s": round(thr, 1),
        "bare_sac_torch_threads_2_updates_per_s": round(bare2, 1),
        "ratio_real_learner_threads_2_over_bare": round(thr / bare, 3),
        "ratio_real_learner_threads_2_over_bare_torch_threads_2": round(thr / bare2, 3),
        "real_learner_processes_2_per_step_updates_per_s": round(proc1, 1),
        "real_learner_processes_2_per_rollout_updates_per_s": round(proc50, 1),
        "ratio_real_learner_processes_2_per_step_over_bare": round(proc1 / bare, 3),
        "ratio_real_learner_processes_2_per_rollout_over_bare": round(proc50 / bare, 3),
        "ratio_real_learner_processes_2_per_rollout_over_bare_torch_threads_2": round(proc50 / bare2, 3),
        "sac_step_mflop": round(sac_flops / 1e6, 1),
        "meta_step_mflop": round(meta_flops / 1e6, 1),
        "matmul_flop_ceiling_ratio": round(ceiling, 3),
        "ratio_real_over_ceiling": round(real / bare / ceiling, 3),
        "meta_rows_with_next_window": round(float(live.mean()), 3),
        "target_ratio": 0.8,
        "batch_size": 256,
        "hidden": 128,
        "torch_threads": 1,
        "rounds": args.rounds,
        "updates_per_round": args.updates,
    }
    for k, v in result.items():
        print(f"{k:32s} {v}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
