"""Embeddings phi(o) for SILO's sub-goal check, besides the simulator's true block position.

`wrap_env(env, cfg)` is the one place the runners (`silo.train`, `silo.evaluate_cli`) apply
`TrainConfig.embedding`: "state" leaves the env as it is (phi = the block's true xyz); with
"position-predictor" phi is the CNN prediction of `silo.embeddings.position_predictor` from a
rendered frame (paper Sec. 3.3, App. B.4). Importing this package is light: torch and MuJoCo
load only when a predictor is used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from silo.config import EMBEDDING_CHOICES

if TYPE_CHECKING:
    from silo.config import TrainConfig

__all__ = ["EMBEDDING_CHOICES", "wrap_env"]


def wrap_env(env: Any, cfg: TrainConfig) -> Any:
    """`env` with `cfg.embedding` applied to `info["achieved_goal"]` (identity for "state")."""
    if cfg.embedding == "state":
        return env
    if cfg.embedding == "position-predictor":
        from silo.embeddings.position_predictor import PositionPredictorEmbedding, load_predictor

        return PositionPredictorEmbedding(env, load_predictor(cfg.embedding_weights))
    raise ValueError(f"unknown embedding {cfg.embedding!r}; expected one of {EMBEDDING_CHOICES}")
