"""Learner speed: gradient steps/s of the real SILO update against a bare SAC update.

real = sample from the episode replay with HER relabeling + one SAC step + one meta double-DQN
step (what `SiloAgent.update` does per gradient step); bare = one SAC step on a pre-made
random batch of the same shapes (no sampling, no HER, no meta). Both run in this process,
interleaved over several rounds, one torch thread; the figure that matters is the ratio
real / bare (target >= 0.8). Also measured, to show where the rest goes: the SAC step on sampled
batches (sampling + HER cost) and a bare SAC step plus a bare meta double-DQN step on pre-made
batches (the meta's own cost; the paper updates both networks 50 times per rollout), and the
real update with `meta_update_every = 5` (the meta step on every fifth gradient step only).
Then the same real update with `learner_threads = 2` (the meta step on a second thread beside the
SAC step; the same numbers), and with `learner_processes = 2` (each call's meta steps in a child
process beside the SAC steps, `silo.meta_worker`; the same numbers), against the bare SAC step on
one thread and on two torch threads (the fair baseline for a learner given two cores). The
process figures are measured per gradient step (`update(1)`, one round trip per step), per chunk
of 10 (`update(10)`, what the distributed learner calls, `update_chunk`) and per rollout
(`update(50)`, the paper's schedule that `silo train` runs). The headline,
`ratio_two_processes_over_best_bare`, is the per-rollout figure against the faster of the two bare
SAC baselines (one or two torch threads), so the two-core update is not credited with a second
core the baseline was denied.
Last, the matrix-multiply FLOPs of one SAC step and one meta step (counted by torch's
`FlopCounterMode`, forward and backward): at these sizes most of both steps is matmul, so
sac / (sac + meta) is the ratio the real update could reach if it ran its matmuls as fast as the
bare SAC step does and everything else were free (a ceiling for the one-thread ratio).
Writes bench/results/learner_speed.json.

Every figure is timed once per round, all of them in turn, over several rounds; each ratio is the
median over rounds of the two figures of the same round (paired: the machine's speed drifts
between rounds on a shared host), the rates are medians over rounds.

    python bench/learner_speed.py [--updates 100] [--rounds 9]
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
META_EVERY = 5
"""`meta_update_every` of the sparse-meta figure."""


def filled_agent(
    episodes: int = 200, learner_threads: int = 1, learner_processes: int = 1, meta_update_every: int = 1
) -> SiloAgent:
    cfg = TrainConfig(
        meta="learned",
        updates_per_episode=1,
        learner_threads=learner_threads,
        learner_processes=learner_processes,
        meta_update_every=meta_update_every,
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


def rate(fn: Callable[[], object], n: int) -> float:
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
    parser.add_argument("--updates", type=int, default=100, help="gradient steps per timing")
    parser.add_argument("--rounds", type=int, default=9, help="rounds; ratios are paired within a round")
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

    sparse_meta = filled_agent(meta_update_every=META_EVERY)
    threaded = filled_agent(learner_threads=2)
    two_proc = filled_agent(learner_processes=2)

    # name -> (call, gradient steps per call, torch threads while timed); each round times every
    # one for ~`updates` gradient steps
    runs: dict[str, tuple[Callable[[], object], int, int]] = {
        "real": (lambda: agent.update(1), 1, 1),
        "bare": (lambda: agent.low.update(bare_batch), 1, 1),
        "sampled_sac": (lambda: agent.low.update(agent.low_replay.sample(256, 0.8, rng)), 1, 1),
        "bare_sac_plus_meta": (bare_both, 1, 1),
        "meta_every": (lambda: sparse_meta.update(META_EVERY), META_EVERY, 1),
        "threads_2": (lambda: threaded.update(1), 1, 1),
        "bare_torch_threads_2": (lambda: agent.low.update(bare_batch), 1, 2),
        "processes_2_per_step": (lambda: two_proc.update(1), 1, 1),
        "processes_2_per_chunk_10": (lambda: two_proc.update(10), 10, 1),
        "processes_2_per_rollout": (lambda: two_proc.update(50), 50, 1),
    }
    for fn, _, _ in runs.values():  # warm up (also starts the meta worker)
        fn()
    rates: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(args.rounds):
        for name, (fn, per_call, threads) in runs.items():
            torch.set_num_threads(threads)
            rates[name].append(per_call * rate(fn, max(1, args.updates // per_call)))
        torch.set_num_threads(1)
    two_proc.close()
    med = statistics.median

    def paired(num: str, den: str | tuple[str, str]) -> float:
        """Median over rounds of num / den within the same round (den: one name, or the faster of two)."""
        names = (den,) if isinstance(den, str) else den
        return med(rates[num][i] / max(rates[d][i] for d in names) for i in range(args.rounds))

    real, bare, sac_sampled, both = (med(rates[k]) for k in ("real", "bare", "sampled_sac", "bare_sac_plus_meta"))
    thr, bare2 = med(rates["threads_2"]), med(rates["bare_torch_threads_2"])
    proc1, proc10, proc50 = (med(rates[f"processes_2_per_{k}"]) for k in ("step", "chunk_10", "rollout"))
    sac_flops = matmul_flops(lambda: agent.low.update(bare_batch))
    meta_flops = matmul_flops(lambda: agent.learned_meta.update(meta_batch))
    ceiling = sac_flops / (sac_flops + meta_flops)
    live = (meta_batch["next_mask"].sum(-1) > 0) & (meta_batch["done"] == 0)  # rows whose next window is evaluated
    result = {
        "real_updates_per_s": round(real, 1),
        "bare_sac_updates_per_s": round(bare, 1),
        "sampled_sac_updates_per_s": round(sac_sampled, 1),
        "ratio_real_over_bare": round(paired("real", "bare"), 3),
        "ratio_sampled_sac_over_bare": round(paired("sampled_sac", "bare"), 3),
        "bare_sac_plus_meta_updates_per_s": round(both, 1),
        "ratio_real_over_bare_sac_plus_meta": round(paired("real", "bare_sac_plus_meta"), 3),
        f"real_meta_update_every_{META_EVERY}_updates_per_s": round(med(rates["meta_every"]), 1),
        f"ratio_meta_update_every_{META_EVERY}_over_real": round(paired("meta_every", "real"), 3),
        "real_learner_threads_2_updates_per_s": round(thr, 1),
        "bare_sac_torch_threads_2_updates_per_s": round(bare2, 1),
        "ratio_real_learner_threads_2_over_bare": round(paired("threads_2", "bare"), 3),
        "ratio_real_learner_threads_2_over_bare_torch_threads_2": round(paired("threads_2", "bare_torch_threads_2"), 3),
        "real_learner_processes_2_per_step_updates_per_s": round(proc1, 1),
        "real_learner_processes_2_per_chunk_10_updates_per_s": round(proc10, 1),
        "real_learner_processes_2_per_rollout_updates_per_s": round(proc50, 1),
        "ratio_real_learner_processes_2_per_step_over_bare": round(paired("processes_2_per_step", "bare"), 3),
        "ratio_real_learner_processes_2_per_chunk_10_over_bare": round(paired("processes_2_per_chunk_10", "bare"), 3),
        "ratio_real_learner_processes_2_per_rollout_over_bare": round(paired("processes_2_per_rollout", "bare"), 3),
        "ratio_real_learner_processes_2_per_rollout_over_bare_torch_threads_2": round(
            paired("processes_2_per_rollout", "bare_torch_threads_2"), 3
        ),
        "ratio_two_processes_over_best_bare": round(
            paired("processes_2_per_rollout", ("bare", "bare_torch_threads_2")), 3
        ),
        "ratio_two_processes_over_best_bare_per_round": [
            round(rates["processes_2_per_rollout"][i] / max(rates["bare"][i], rates["bare_torch_threads_2"][i]), 3)
            for i in range(args.rounds)
        ],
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
