"""The control plane of a distributed run: a few small Redis keys beside the replay.

Keys (prefix `p`, the replay's key prefix, so one prefix = one run):

- `p:ctl:stop`       string: set (to a reason) when the run is over; actors and the evaluator stop;
- `p:ctl:learner`    hash: the learner's progress: `consumed_n` (global insert number of the last
                     episode it mirrored), `env_steps`, `episodes`, `updates`, `version`,
                     `time` (unix seconds of the update), `pid`;
- `p:ctl:evals`      list: one JSON object per periodic evaluation (appended by the evaluator,
                     read by the learner for metrics.csv / TensorBoard);
- `p:ctl:endpoints`  hash: role -> "host:port" of each process's Prometheus endpoint;
- `p:ctl:pids`       hash: role ("actor-0", "evaluator") -> pid of the process in that role now;
- `p:ctl:restarts`   hash: process kind ("redis", "learner", "actor", "evaluator", "meta_worker")
                     -> how often one was restarted after it died (`silo_restarts_total`);
- `p:ctl:deadline`   string: unix seconds by which a run with a time budget writes its result
                     (set once per invocation, first writer wins: a restarted learner keeps it).

`consumed_n` drives the actors' back-pressure: an actor pauses while the replay holds more
than `max_lead` episodes the learner has not consumed yet (see `services.actor`).
"""

from __future__ import annotations

import json
import time
from typing import Any

import redis


def _text(v: bytes | str) -> str:
    return v.decode(errors="replace") if isinstance(v, bytes) else str(v)


class ControlPlane:
    """Typed access to the `p:ctl:*` keys on one redis-py client (see the module docstring)."""

    def __init__(self, client: redis.Redis, key_prefix: str = "silo") -> None:
        self.r = client
        self.prefix = key_prefix
        self.stop_key = f"{key_prefix}:ctl:stop"
        self.learner_key = f"{key_prefix}:ctl:learner"
        self.evals_key = f"{key_prefix}:ctl:evals"
        self.endpoints_key = f"{key_prefix}:ctl:endpoints"
        self.stats_key = f"{key_prefix}:stats"
        self.pids_key = f"{key_prefix}:ctl:pids"
        self.restarts_key = f"{key_prefix}:ctl:restarts"
        self.deadline_key = f"{key_prefix}:ctl:deadline"

    # -- stop --------------------------------------------------------------------------------
    def request_stop(self, reason: str = "done") -> None:
        """Tell every actor and the evaluator to finish their current episode and return."""
        self.r.set(self.stop_key, reason.encode())

    def clear_stop(self) -> None:
        self.r.delete(self.stop_key)

    def stop_requested(self) -> str | None:
        """The stop reason, or None while the run goes on. Raises redis.RedisError."""
        v = self.r.get(self.stop_key)
        return None if v is None else _text(v)

    # -- deadline ----------------------------------------------------------------------------
    def set_deadline(self, unix_s: float) -> float:
        """The run's deadline: `unix_s` unless one is set already (then that one); unix seconds."""
        self.r.set(self.deadline_key, repr(float(unix_s)).encode(), nx=True)
        value = self.r.get(self.deadline_key)
        return float(_text(value)) if value is not None else float(unix_s)

    def clear_deadline(self) -> None:
        """Forget the deadline (a new invocation of the run sets its own)."""
        self.r.delete(self.deadline_key)

    # -- learner progress --------------------------------------------------------------------
    def set_progress(self, **values: int | float) -> None:
        """Overwrite fields of the learner's progress hash (`time` is added)."""
        mapping: dict[str, Any] = {k: str(v) for k, v in values.items()}
        mapping["time"] = f"{time.time():.3f}"
        self.r.hset(self.learner_key, mapping=mapping)  # type: ignore[arg-type]

    def progress(self) -> dict[str, float]:
        raw = self.r.hgetall(self.learner_key)
        out: dict[str, float] = {}
        for k, v in raw.items():
            try:
                out[_text(k)] = float(v)
            except ValueError:
                continue
        return out

    def lead(self) -> int:
        """Episodes stored in the replay that the learner has not consumed yet (>= 0).

        One round trip (a pipeline of two HGETs). Before the learner reported anything, every
        stored episode counts as not consumed.
        """
        pipe = self.r.pipeline(transaction=False)
        pipe.hget(self.stats_key, "episodes")
        pipe.hget(self.learner_key, "consumed_n")
        stored, consumed = pipe.execute()
        return max(0, int(stored or 0) - int(float(consumed or 0)))

    # -- evaluations -------------------------------------------------------------------------
    def push_eval(self, result: dict[str, Any]) -> int:
        """Append one evaluation result (JSON-able); returns the list's new length."""
        return int(self.r.rpush(self.evals_key, json.dumps(result).encode()))

    def evals(self, start: int = 0) -> list[dict[str, Any]]:
        """Evaluation results from index `start` on (oldest first)."""
        return [json.loads(v) for v in self.r.lrange(self.evals_key, start, -1)]

    # -- endpoints ---------------------------------------------------------------------------
    def register_endpoint(self, role: str, address: str) -> None:
        self.r.hset(self.endpoints_key, role, address)

    def endpoints(self) -> dict[str, str]:
        return {_text(k): _text(v) for k, v in self.r.hgetall(self.endpoints_key).items()}

    # -- processes ---------------------------------------------------------------------------
    def register_pid(self, role: str, pid: int) -> None:
        self.r.hset(self.pids_key, role, str(pid))

    def pids(self) -> dict[str, int]:
        return {_text(k): int(v) for k, v in self.r.hgetall(self.pids_key).items()}

    def count_restart(self, kind: str, n: int = 1) -> int:
        """Count `n` restarts of a process of `kind` after it died; returns the new total."""
        return int(self.r.hincrby(self.restarts_key, kind, n))

    def restarts(self) -> dict[str, int]:
        """Process kind -> restarts counted (see the module docstring)."""
        return {_text(k): int(v) for k, v in self.r.hgetall(self.restarts_key).items()}

    def reset(self, endpoints: bool = True) -> None:
        """Delete the control keys (a fresh run on an empty replay); `endpoints=False` keeps the
        endpoint and pid registries, the restart counts and the deadline (processes started beside
        the learner have registered already; the driver set the deadline)."""
        keys = [self.stop_key, self.learner_key, self.evals_key]
        if endpoints:
            keys += [self.endpoints_key, self.pids_key, self.restarts_key, self.deadline_key]
        self.r.delete(*keys)
