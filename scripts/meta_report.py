"""What has the learned meta policy learned? Its replay, its Q-values and its held-out picks.

    python scripts/meta_report.py runs-v2/furniture-assembly/learned-s0/checkpoint \
        [--last 300] [--eval-num 100] [--out FILE]

From a run's checkpoint folder (needs `replay.npz`, so a run folder, not a release):
- the meta replay: how often each window offset k (pick = last reached frame + 1 + k) was
  chosen and the meta reward it earned (1 = the low-level reached it), overall and over the
  last `--last` transitions;
- the meta Q-network's mean Q(o, o_{i+1+k}) per k and the greedy Eq. 1 pick over those same
  last transitions;
- with `--eval-num N`, a greedy evaluation on the first N held-out demos: how often each
  offset was picked and reached, split into each episode's first pick and the rest.
Prints JSON and writes it to `--out` (default: `<checkpoint>/../meta_report.json`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file

from silo.agents.meta import LearnedMeta, eq1_scores
from silo.checkpoint import read_config
from silo.evaluate_cli import run_eval


def _by_k(choice: np.ndarray, reward: np.ndarray, w: int) -> dict[str, dict[str, float]]:
    return {
        str(k): {"n": int((choice == k).sum()), "reward": float(reward[choice == k].mean())}
        for k in range(w)
        if (choice == k).any()
    }


def replay_report(ckpt: Path, last: int) -> dict[str, Any]:
    cfg = read_config(ckpt)
    with np.load(ckpt / "replay.npz", allow_pickle=False) as z:
        n, _, inserted, _ = (int(x) for x in z["meta.counters"])
        obs, cands, mask = (z[f"meta.data.{k}"][:n] for k in ("obs", "cands", "mask"))
        choice = z["meta.data.choice"][:n].astype(np.int64)
        reward = z["meta.data.reward"][:n]
    if inserted > n:
        raise ValueError(f"{ckpt}: the meta replay has wrapped; this report reads it in insertion order")
    meta = LearnedMeta(obs.shape[1], cands.shape[2], cfg.hidden, gamma_m=cfg.meta_gamma)
    weights = load_file(str(ckpt / "weights.safetensors"))
    meta.load_state_dict({k[5:]: v for k, v in weights.items() if k.startswith("meta.")})
    tail = slice(max(0, n - last), n)
    with torch.no_grad():
        o, c, m = (torch.as_tensor(x[tail]) for x in (obs, cands, mask))
        q = meta.q.window(o, c)
        greedy = eq1_scores(q, m, cfg.meta_gamma).argmax(-1).numpy()
    valid = m.numpy() > 0
    w = cands.shape[1]
    return {
        "meta_transitions": n,
        "choices_all": _by_k(choice, reward, w),
        f"choices_last_{last}": _by_k(choice[tail], reward[tail], w),
        f"mean_q_by_k_last_{last}": [float(q[:, k][valid[:, k]].mean()) for k in range(w)],
        f"greedy_pick_by_k_last_{last}": np.bincount(greedy, minlength=w).tolist(),
    }


def eval_report(ckpt: Path, num: int, w: int) -> dict[str, Any]:
    res = run_eval(ckpt, None, num, keep_paths=True)
    first: dict[int, list[bool]] = {k: [] for k in range(w)}
    later: dict[int, list[bool]] = {k: [] for k in range(w)}
    for ep in res["episodes"]:
        prev = -1
        for j, g in enumerate(ep["chosen"]):
            (first if j == 0 else later)[g - prev - 1].append(g in ep["reached"])
            prev = g

    def summary(d: dict[int, list[bool]]) -> dict[str, dict[str, float]]:
        return {str(k): {"n": len(v), "reach_rate": float(np.mean(v))} for k, v in d.items() if v}

    return {
        "num_demos": res["num_demos"],
        "success_rate": res["success_rate"],
        "coverage": res["coverage"],
        "first_pick_by_k": summary(first),
        "later_picks_by_k": summary(later),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", type=Path)
    p.add_argument("--last", type=int, default=300)
    p.add_argument("--eval-num", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    report = {"checkpoint": str(a.checkpoint), **replay_report(a.checkpoint, a.last)}
    if a.eval_num:
        report["eval"] = eval_report(a.checkpoint, a.eval_num, read_config(a.checkpoint).meta_window)
    text = json.dumps(report, indent=2)
    print(text)
    out = a.out or a.checkpoint.parent / "meta_report.json"
    out.write_text(text + "\n")


if __name__ == "__main__":
    main()
