"""Schema-first encoding of hierarchical episodes for the wire and for Redis: no pickle.

An encoded episode is a dict of named byte strings: `header` (UTF-8 JSON: schema version,
actor id, sequence number, and for each array its dtype and shape) and one raw little-endian
numpy buffer per array. `decode_episode` checks the schema version, every declared shape
against the buffer size, and finiteness, and raises `WireError` naming the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from silo.arrays import FloatArray
from silo.replay import LowEpisode, MetaTransition

SCHEMA_VERSION = 1
_LOW = ("obs", "achieved", "goals", "actions")
_META = ("obs", "cands", "mask", "next_obs", "next_cands", "next_mask")


class WireError(ValueError):
    """A malformed encoded episode; the message names the field."""


@dataclass(frozen=True)
class EpisodeRecord:
    """One actor episode as stored in the replay: low-level episode + its meta transitions."""

    actor_id: int
    seq: int
    low: LowEpisode
    meta: list[MetaTransition]
    env_steps: int
    policy_version: int = 0


def _put(arrays: dict[str, FloatArray], fields: dict[str, bytes], specs: dict[str, list[int]], name: str) -> None:
    arr = np.ascontiguousarray(arrays[name], dtype="<f4")
    fields[name] = arr.tobytes()
    specs[name] = list(arr.shape)


def encode_episode(rec: EpisodeRecord) -> dict[str, bytes]:
    arrays: dict[str, FloatArray] = {f"low.{k}": getattr(rec.low, k) for k in _LOW}
    m = rec.meta
    for k in _META:
        arrays[f"meta.{k}"] = np.stack([getattr(t, k) for t in m]) if m else np.zeros((0,))
    arrays["meta.scalars"] = (
        np.array([[t.choice, t.reward, float(t.done)] for t in m], dtype=np.float32) if m else np.zeros((0, 3))
    )
    fields: dict[str, bytes] = {}
    specs: dict[str, list[int]] = {}
    for name in arrays:
        _put(arrays, fields, specs, name)
    header = {
        "schema_version": SCHEMA_VERSION,
        "actor_id": rec.actor_id,
        "seq": rec.seq,
        "env_steps": rec.env_steps,
        "policy_version": rec.policy_version,
        "terminated": bool(rec.low.terminated),
        "num_meta": len(m),
        "shapes": specs,
    }
    fields["header"] = json.dumps(header).encode()
    return fields


def decode_episode(fields: dict[bytes | str, bytes]) -> EpisodeRecord:
    f = {(k.decode() if isinstance(k, bytes) else k): v for k, v in fields.items()}
    try:
        header = json.loads(f["header"])
    except (KeyError, ValueError, UnicodeDecodeError) as exc:
        raise WireError(f"episode header missing or not JSON: {exc}") from exc
    if header.get("schema_version") != SCHEMA_VERSION:
        raise WireError(f"episode schema_version {header.get('schema_version')!r}, expected {SCHEMA_VERSION}")
    arrays: dict[str, FloatArray] = {}
    for name, shape in header.get("shapes", {}).items():
        if name not in f:
            raise WireError(f"episode field {name!r} missing")
        n = int(np.prod(shape)) if shape else 1
        if len(f[name]) != 4 * n:
            raise WireError(f"episode field {name!r}: {len(f[name])} bytes for shape {shape}")
        arr = np.frombuffer(f[name], dtype="<f4").reshape(shape).astype(np.float32)
        if not np.all(np.isfinite(arr)):
            raise WireError(f"episode field {name!r} has non-finite values")
        arrays[name] = arr
    try:
        low = LowEpisode(**{k: arrays[f"low.{k}"] for k in _LOW}, terminated=bool(header["terminated"]))
        meta = []
        for i in range(int(header["num_meta"])):
            choice, reward, done = arrays["meta.scalars"][i]
            meta.append(
                MetaTransition(
                    **{k: arrays[f"meta.{k}"][i] for k in _META},
                    choice=int(choice),
                    reward=float(reward),
                    done=bool(done),
                )
            )
        return EpisodeRecord(
            actor_id=int(header["actor_id"]),
            seq=int(header["seq"]),
            low=low,
            meta=meta,
            env_steps=int(header["env_steps"]),
            policy_version=int(header.get("policy_version", 0)),
        )
    except (KeyError, IndexError, ValueError, TypeError) as exc:
        raise WireError(f"episode does not fit its schema: {exc}") from exc
