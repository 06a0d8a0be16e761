"""The port plan of a run: which port each endpoint listens on.

`--metrics-port` P (default 9100): learner P, replay stats P + 1, evaluator P + 2, actor i
P + 10 + i; P = 0: free ports everywhere (each process picks its own, the learner's is chosen
here so that restarts reuse it); P < 0: no metrics endpoints. gRPC weights: `--grpc-port`
(0: a free port, fixed for the run). The plan is written to `<out>/run.json` as "ports".
"""

from __future__ import annotations

from services.driver.options import DistributedOptions
from silo.distributed.runtime import free_port


def plan_ports(opts: DistributedOptions) -> dict[str, int]:
    """{"grpc", "learner_metrics", "replay_metrics", "evaluator_metrics", "actor_metrics_base"} -> port
    (0: the process picks a free one; negative: none)."""
    p = opts.metrics_port
    return {
        "grpc": opts.grpc_port or free_port(),
        "learner_metrics": p if p < 0 else (p or free_port()),
        "replay_metrics": p if p < 0 else (p + 1 if p else 0),
        "evaluator_metrics": p if p < 0 else (p + 2 if p else 0),
        "actor_metrics_base": p if p < 0 else (p + 10 if p else 0),
    }


def actor_metrics_port(ports: dict[str, int], index: int) -> int:
    """Actor `index`'s metrics port: base + index, or the base itself (0: free, < 0: none)."""
    base = ports["actor_metrics_base"]
    return base + index if base > 0 else base
