"""The actor side of weight serving: `WeightClient` (one RPC per call) and `WeightSubscriber`.

    client = WeightClient("learner:50051")             # token from $SILO_GRPC_TOKEN if set
    sub = WeightSubscriber(client, lambda v, w: agent.load_weights(w, strict=False))
    sub.start()
    while True:
        sub.maybe_update(every_k_episodes=10)          # cheap unless there is something new
        run_episode()

Weights are decoded with `safetensors.torch.load` from the received bytes; nothing is unpickled.
RPC failures surface as `grpc.RpcError` from `WeightClient`; `WeightSubscriber` absorbs them
(reconnecting with exponential backoff) and counts them instead.
"""

from __future__ import annotations

import logging
import random
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
import torch
from safetensors.torch import load as st_load

from silo.distributed.auth import bearer_metadata, channel_credentials, resolve_token
from silo.distributed.weights_service import MAX_MESSAGE_BYTES

try:
    from silo._proto.silo.v1 import weights_pb2 as pb
    from silo._proto.silo.v1 import weights_pb2_grpc as pb_grpc
except ImportError as exc:  # pragma: no cover - depends on the checkout
    raise ImportError("generated gRPC code is missing: run `make setup` or `python scripts/gen_proto.py`") from exc

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FetchedWeights:
    """One GetWeights answer, decoded."""

    version: int
    learner_step: int
    publisher_id: str
    config_json: str
    weights: dict[str, torch.Tensor]
    payload_bytes: int


@dataclass(frozen=True)
class VersionInfo:
    """One WatchWeights message."""

    version: int
    learner_step: int
    publisher_id: str


@dataclass(frozen=True)
class LearnerStatusInfo:
    """A GetStatus answer (see `silo.v1.Status` for the fields' meaning)."""

    version: int
    learner_step: int
    env_steps: int
    replay_size: int
    updates_per_s: float
    task: str
    meta: str
    publisher_id: str


def client_options(max_message_bytes: int = MAX_MESSAGE_BYTES) -> list[tuple[str, Any]]:
    """Channel options: receive limit for weights, keepalive, and a short reconnect backoff.

    gRPC's default reconnect backoff grows to 120 s; capping it at 5 s lets actors find a
    restarted learner quickly.
    """
    return [
        ("grpc.max_receive_message_length", max_message_bytes),
        ("grpc.keepalive_time_ms", 30_000),
        ("grpc.keepalive_timeout_ms", 10_000),
        ("grpc.keepalive_permit_without_calls", 1),
        ("grpc.initial_reconnect_backoff_ms", 100),
        ("grpc.min_reconnect_backoff_ms", 100),
        ("grpc.max_reconnect_backoff_ms", 5_000),
    ]


class WeightClient:
    """Blocking client of `silo.v1.WeightService` on one channel (thread-safe, like the channel).

    target: "host:port". token: bearer token; None reads `$SILO_GRPC_TOKEN`, "" sends none.
    root_cert: PEM path or bytes of the CA that signed the server's certificate; when given the
    channel uses TLS (`server_name` overrides the name checked against the certificate).
    timeout_s: deadline of each unary call (seconds); the watch stream has none.
    """

    def __init__(
        self,
        target: str,
        token: str | None = None,
        root_cert: Path | str | bytes | None = None,
        *,
        timeout_s: float = 10.0,
        server_name: str | None = None,
        options: Sequence[tuple[str, Any]] | None = None,
    ) -> None:
        self.target = target
        self.timeout_s = timeout_s
        self._metadata = bearer_metadata(resolve_token(token))
        opts = list(client_options()) + list(options or ())
        if root_cert is not None:
            if server_name:
                opts.append(("grpc.ssl_target_name_override", server_name))
            self.channel = grpc.secure_channel(target, channel_credentials(root_cert), options=opts)
        else:
            self.channel = grpc.insecure_channel(target, options=opts)
        self._stub = pb_grpc.WeightServiceStub(self.channel)

    # -- calls -----------------------------------------------------------------------------
    def fetch(self, min_version: int = 0, timeout_s: float | None = None) -> FetchedWeights:
        """GetWeights, decoded. The answer may be older than `min_version` (see the proto).

        Raises grpc.RpcError (UNAVAILABLE before the first publish or while the server is down),
        ValueError if the payload is not valid safetensors.
        """
        reply: pb.Weights = self._stub.GetWeights(
            pb.GetWeightsRequest(min_version=min_version),
            timeout=timeout_s or self.timeout_s,
            metadata=self._metadata,
        )
        try:
            weights = st_load(reply.safetensors)
        except Exception as exc:  # safetensors raises its own error type
            raise ValueError(f"version {reply.version}: payload is not valid safetensors: {exc}") from exc
        return FetchedWeights(
            reply.version, reply.learner_step, reply.publisher_id, reply.config_json, weights, len(reply.safetensors)
        )

    def get(self, min_version: int = 0, timeout_s: float | None = None) -> tuple[int, dict[str, torch.Tensor]]:
        """(version, weights) of the latest version; see `fetch`."""
        got = self.fetch(min_version, timeout_s)
        return got.version, got.weights

    def latest(self) -> tuple[int, dict[str, torch.Tensor]]:
        """(version, weights): the newest published weights."""
        return self.get()

    def watch_info(self, after_version: int = 0) -> Iterator[VersionInfo]:
        """Stream of versions > `after_version`, newest-only when they come faster than read.

        Closing the iterator (or leaving a `for` loop) cancels the stream. Raises grpc.RpcError
        when the stream breaks (server stopped: UNAVAILABLE or CANCELLED).
        """
        call = self._stub.WatchWeights(pb.WatchRequest(after_version=after_version), metadata=self._metadata)
        try:
            for msg in call:
                yield VersionInfo(msg.version, msg.learner_step, msg.publisher_id)
        finally:
            call.cancel()

    def watch(self, after_version: int = 0) -> Iterator[int]:
        """Like `watch_info`, the version numbers only."""
        for info in self.watch_info(after_version):
            yield info.version

    def status(self, timeout_s: float | None = None) -> LearnerStatusInfo:
        """GetStatus (no weights transferred). Raises grpc.RpcError."""
        s: pb.Status = self._stub.GetStatus(
            pb.StatusRequest(), timeout=timeout_s or self.timeout_s, metadata=self._metadata
        )
        return LearnerStatusInfo(
            s.version, s.learner_step, s.env_steps, s.replay_size, s.updates_per_s, s.task, s.meta, s.publisher_id
        )

    def _open_watch(self, after_version: int) -> Any:
        """The raw WatchWeights call (an iterator that also has `.cancel()`), for the subscriber."""
        return self._stub.WatchWeights(pb.WatchRequest(after_version=after_version), metadata=self._metadata)

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> WeightClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class WeightSubscriber:
    """Keeps track of the learner's latest version in a background thread; applies weights on demand.

    The thread holds a WatchWeights stream (from version 0, so the current version arrives at
    once) and records the newest (publisher_id, version) it hears of. When the stream breaks it
    reconnects after `backoff_initial_s`, doubling up to `backoff_max_s` (with +-20 % jitter),
    and resets the backoff once a message arrives.

    `maybe_update` runs in the caller's thread: it fetches and calls `apply(version, weights)` only
    when the watch has reported something not yet applied, or (if `every_k_episodes` > 0) when k
    calls have passed since the last fetch (a polling fallback while the watch is down). A failed
    fetch is logged and counted and leaves the current weights in place.

    lag = latest_known_version - applied_version, counted within the latest publisher (when the
    learner restarted and versions started again, every version of the new one counts as unapplied).
    """

    def __init__(
        self,
        client: WeightClient,
        apply: Callable[[int, dict[str, torch.Tensor]], None],
        *,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 5.0,
    ) -> None:
        if backoff_initial_s <= 0 or backoff_max_s < backoff_initial_s:
            raise ValueError("need 0 < backoff_initial_s <= backoff_max_s")
        self.client = client
        self.apply = apply
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self._lock = threading.Lock()
        self._known_cond = threading.Condition(self._lock)
        self._known: tuple[str, int] | None = None  # (publisher_id, version) heard of
        self._applied: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._call: Any = None
        self._thread: threading.Thread | None = None
        self._episodes_since_fetch = 0
        self.connected = False
        self.reconnects = 0
        self.stream_errors = 0
        self.fetch_errors = 0
        self.fetches = 0

    # -- state -----------------------------------------------------------------------------
    @property
    def latest_known_version(self) -> int:
        with self._lock:
            return self._known[1] if self._known else 0

    @property
    def applied_version(self) -> int:
        with self._lock:
            return self._applied[1] if self._applied else 0

    @property
    def lag(self) -> int:
        """Versions published but not applied (>= 0)."""
        with self._lock:
            if self._known is None:
                return 0
            if self._applied is None or self._applied[0] != self._known[0]:
                return self._known[1]
            return max(0, self._known[1] - self._applied[1])

    def pending(self) -> bool:
        """Whether the watch has reported a version that is not applied."""
        with self._lock:
            return self._known is not None and self._known != self._applied

    def wait_for_version(self, version: int, timeout_s: float) -> bool:
        """Block until a version >= `version` is known (True) or `timeout_s` passes (False)."""
        with self._known_cond:
            return self._known_cond.wait_for(lambda: self._known is not None and self._known[1] >= version, timeout_s)

    # -- background watch ------------------------------------------------------------------
    def start(self) -> WeightSubscriber:
        if self._thread is not None:
            raise RuntimeError("WeightSubscriber already started")
        self._thread = threading.Thread(target=self._run, name="silo-weight-watch", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        backoff = self.backoff_initial_s
        first = True
        while not self._stop.is_set():
            if not first:
                self.reconnects += 1
            first = False
            try:
                call = self.client._open_watch(0)
                with self._lock:
                    self._call = call
                if self._stop.is_set():
                    call.cancel()
                    break
                for msg in call:
                    self.connected = True
                    backoff = self.backoff_initial_s
                    with self._known_cond:
                        known = self._known
                        if known is None or known[0] != msg.publisher_id or known[1] < msg.version:
                            self._known = (msg.publisher_id, msg.version)  # never regress (a fetch may be ahead)
                        self._known_cond.notify_all()
                if not self._stop.is_set():
                    log.info("weight watch ended by the server; reconnecting")
            except grpc.RpcError as exc:
                if self._stop.is_set():
                    break
                self.stream_errors += 1
                log.info("weight watch broke (%s); reconnecting in %.2fs", _code(exc), backoff)
            except Exception:  # a bug must not silently end the watch thread
                self.stream_errors += 1
                log.exception("weight watch failed; reconnecting in %.2fs", backoff)
            finally:
                self.connected = False
                with self._lock:
                    self._call = None
            if self._stop.wait(backoff * random.uniform(0.8, 1.2)):
                break
            backoff = min(self.backoff_max_s, backoff * 2)

    # -- applying --------------------------------------------------------------------------
    def maybe_update(self, every_k_episodes: int = 0) -> bool:
        """Call once per episode. Fetches and applies new weights when the watch reported a version
        not yet applied, or when `every_k_episodes` > 0 calls have passed since the last fetch.
        Returns True when `apply` was called."""
        self._episodes_since_fetch += 1
        due = every_k_episodes > 0 and self._episodes_since_fetch >= every_k_episodes
        if not (self.pending() or due):
            return False
        return self.update_now()

    def update_now(self) -> bool:
        """Fetch the latest weights and apply them if they differ from the applied ones."""
        self._episodes_since_fetch = 0
        try:
            got = self.client.fetch()
        except (grpc.RpcError, ValueError) as exc:
            self.fetch_errors += 1
            log.warning("weight fetch failed (%s); keeping version %d", _code(exc), self.applied_version)
            return False
        self.fetches += 1
        key = (got.publisher_id, got.version)
        with self._lock:
            if key == self._applied:
                return False
        self.apply(got.version, got.weights)
        with self._lock:
            self._applied = key
            if self._known is None or self._known[0] != key[0] or self._known[1] < key[1]:
                self._known = key
        return True

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the background thread (cancels the stream); the client stays open."""
        self._stop.set()
        with self._lock:
            call = self._call
        if call is not None:
            call.cancel()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def __enter__(self) -> WeightSubscriber:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


def _code(exc: BaseException) -> str:
    code = getattr(exc, "code", None)
    if callable(code):
        try:
            return str(code())
        except Exception:
            return type(exc).__name__
    return str(exc)
