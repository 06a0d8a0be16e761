"""Adam step time, fused kernel (what the learners use) against PyTorch's default, same run.

Steps an Adam optimiser over the parameters of the low-level twin critic, actor and meta Q
network (the paper's 2x128 MLPs) with random gradients, alternating the two implementations over
several rounds, one torch thread. Writes bench/results/adam_fused.json.

    python bench/adam_fused.py [--steps 500] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch

from silo.agents.networks import Actor, MetaQ, TwinCritic


def step_ms(params: list[torch.nn.Parameter], steps: int, fused: bool) -> float:
    opt = torch.optim.Adam(params, lr=3e-4, fused=fused)
    for p in params:
        p.grad = torch.randn_like(p)
    for _ in range(20):
        opt.step()
    start = time.perf_counter()
    for _ in range(steps):
        opt.step()
    return (time.perf_counter() - start) / steps * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default="bench/results/adam_fused.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    nets = {"critic": TwinCritic(21, 3, 2, 128), "actor": Actor(21, 3, 2, 128), "meta": MetaQ(21, 3, 128)}
    result: dict[str, float | int] = {}
    for name, net in nets.items():
        params = list(net.parameters())
        plain, fused = [], []
        for _ in range(args.rounds):
            plain.append(step_ms(params, args.steps, fused=False))
            fused.append(step_ms(params, args.steps, fused=True))
        result[f"{name}_default_ms"] = round(statistics.median(plain), 4)
        result[f"{name}_fused_ms"] = round(statistics.median(fused), 4)
        result[f"{name}_speedup"] = round(statistics.median(plain) / statistics.median(fused), 2)
    result.update(rounds=args.rounds, steps_per_round=args.steps, torch_threads=1)
    for k, v in result.items():
        print(f"{k:24s} {v}")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
