"""The learner side of weight serving: `WeightPublisher` and the `silo.v1.WeightService` gRPC server.

The learner calls `WeightPublisher.publish(agent.inference_weights(), learner_step)` after its
updates; `serve_weights(publisher, ...)` serves the latest version to actors over gRPC
(`proto/silo/v1/weights.proto` is the contract: versions, errors, streaming semantics).

Each version is serialised exactly once, at publish time, with `safetensors.torch.save` (no
pickle), straight into the bytes of the `Weights` response, so a GetWeights call costs one copy of
prepared bytes whatever the number of actors. Only the latest version is kept.

Threads: the server is a synchronous gRPC server; every open WatchWeights stream holds one worker
thread while it waits (on the publisher's condition variable), so `max_workers` must exceed the
number of watching actors plus the concurrent unary calls.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import threading
import uuid
import weakref
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, TypedDict

import grpc
import torch
from google.protobuf.message import DecodeError, Message
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from silo.distributed.auth import ServerTLS, TokenAuthInterceptor, resolve_token

try:
    from silo._proto.silo.v1 import weights_pb2 as pb
except ImportError as exc:  # pragma: no cover - depends on the checkout
    raise ImportError("generated gRPC code is missing: run `make setup` or `python scripts/gen_proto.py`") from exc

log = logging.getLogger(__name__)

SERVICE_NAME = "silo.v1.WeightService"
"""Full protobuf name of the service (also its grpc.health.v1 service name)."""

MAX_MESSAGE_BYTES = 64 * 1024 * 1024
"""Largest Weights message the server sends and the client accepts (64 MiB)."""

MAX_REQUEST_BYTES = 1024 * 1024
"""Largest request the server accepts (1 MiB; real requests are a few bytes)."""

WATCH_POLL_S = 1.0
"""How often a waiting WatchWeights handler rechecks that its client is still there (seconds)."""


class LearnerStatus(TypedDict, total=False):
    """What a `status_fn` returns for GetStatus; every key is optional (missing = 0 / "")."""

    env_steps: int
    replay_size: int
    updates_per_s: float
    task: str
    meta: str


@dataclass(frozen=True)
class Snapshot:
    """One published version, ready to send.

    `response` is the serialised `silo.v1.Weights` message; `payload_bytes` the size of its
    safetensors part.
    """

    version: int
    learner_step: int
    publisher_id: str
    response: bytes
    payload_bytes: int


class WeightPublisher:
    """Thread-safe holder of the latest published inference weights.

    Versions are consecutive integers: the first `publish` returns `initial_version + 1` (pass the
    version a resumed learner had reached to keep counting). `publisher_id` is a random id of this
    publisher, sent with every version, that tells clients when versions restart.

    `config_json` (the run's `TrainConfig` as JSON, or "") is sent with every version.
    """

    def __init__(
        self,
        config_json: str = "",
        initial_version: int = 0,
        max_message_bytes: int = MAX_MESSAGE_BYTES,
        publisher_id: str | None = None,
    ) -> None:
        if initial_version < 0:
            raise ValueError(f"initial_version must be >= 0, got {initial_version}")
        if config_json:
            try:
                json.loads(config_json)
            except json.JSONDecodeError as exc:
                raise ValueError(f"config_json is not valid JSON: {exc}") from exc
        self.config_json = config_json
        self.publisher_id = publisher_id or uuid.uuid4().hex
        self.max_message_bytes = max_message_bytes
        self._cond = threading.Condition()
        self._version = initial_version
        self._snapshot: Snapshot | None = None
        self._closed = False
        self._listeners: list[Callable[[Snapshot], None]] = []

    # -- publishing ------------------------------------------------------------------------
    def publish(self, weights: Mapping[str, torch.Tensor], learner_step: int) -> int:
        """Serialise `weights` (any device; copied to CPU, made contiguous), make them the latest
        version and wake every watcher. Returns the new version.

        Raises ValueError for a negative `learner_step`, tensors that safetensors cannot store, or
        a message larger than `max_message_bytes`; RuntimeError after `close()`. The weights are
        serialised outside the lock, so concurrent publishers only serialise on the version bump.
        """
        if learner_step < 0:
            raise ValueError(f"learner_step must be >= 0, got {learner_step}")
        tensors: dict[str, torch.Tensor] = {}
        for key, value in weights.items():
            if not isinstance(key, str) or not isinstance(value, torch.Tensor):
                raise ValueError(
                    f"weights must map str to torch.Tensor, got {type(key).__name__} -> {type(value).__name__}"
                )
            tensors[key] = value.detach().to("cpu").contiguous()
        try:
            payload = st_save(tensors)
        except Exception as exc:  # safetensors raises several types (shared storage, dtypes)
            raise ValueError(f"weights cannot be serialised with safetensors: {exc}") from exc
        with self._cond:
            if self._closed:
                raise RuntimeError("publish after WeightPublisher.close()")
            version = self._version + 1
            response = pb.Weights(
                version=version,
                safetensors=payload,
                config_json=self.config_json,
                learner_step=learner_step,
                publisher_id=self.publisher_id,
            ).SerializeToString()
            if len(response) > self.max_message_bytes:
                raise ValueError(
                    f"weights message is {len(response)} bytes, over max_message_bytes={self.max_message_bytes}"
                )
            self._version = version
            snap = Snapshot(version, learner_step, self.publisher_id, response, len(payload))
            self._snapshot = snap
            listeners = list(self._listeners)
            self._cond.notify_all()
        for fn in listeners:
            try:
                fn(snap)
            except Exception:  # a listener must not break publishing
                log.exception("weight publish listener failed")
        return version

    def close(self) -> None:
        """Stop accepting publishes and end every WatchWeights stream (with OK)."""
        with self._cond:
            self._closed = True
            self._cond.notify_all()

    # -- reading ---------------------------------------------------------------------------
    @property
    def version(self) -> int:
        """Latest published version (`initial_version` before the first publish)."""
        with self._cond:
            return self._version

    @property
    def closed(self) -> bool:
        with self._cond:
            return self._closed

    def snapshot(self) -> Snapshot | None:
        """The latest version (None before the first publish)."""
        with self._cond:
            return self._snapshot

    def latest(self) -> tuple[int, dict[str, torch.Tensor]]:
        """In-process: (version, weights decoded from the latest bytes).

        Raises LookupError before the first publish.
        """
        snap = self.snapshot()
        if snap is None:
            raise LookupError("no weights published yet")
        return snap.version, st_load(pb.Weights.FromString(snap.response).safetensors)

    def wait_newer(self, after_version: int, timeout_s: float | None) -> Snapshot | None:
        """Block until a version > `after_version` exists (returned at once if it already does),
        the publisher is closed, `wake()` is called or `timeout_s` passes; None unless newer."""
        with self._cond:
            if self._snapshot is None or self._snapshot.version <= after_version:
                if not self._closed:
                    self._cond.wait(timeout_s)
            snap = self._snapshot
        return snap if snap is not None and snap.version > after_version else None

    def wake(self) -> None:
        """Wake every `wait_newer` (used when a watcher's RPC ends)."""
        with self._cond:
            self._cond.notify_all()

    def add_listener(self, fn: Callable[[Snapshot], None]) -> None:
        """Call `fn(snapshot)` after each publish (outside the lock; exceptions are logged)."""
        with self._cond:
            self._listeners.append(fn)

    def remove_listener(self, fn: Callable[[Snapshot], None]) -> None:
        with self._cond:
            if fn in self._listeners:
                self._listeners.remove(fn)


# -- the gRPC service ------------------------------------------------------------------------
class _Malformed:
    """Stands in for a request whose bytes did not parse (answered with INVALID_ARGUMENT)."""


_MALFORMED = _Malformed()


def _lenient(message: type[Message]) -> Callable[[bytes], Any]:
    """A request deserialiser that returns `_MALFORMED` instead of raising.

    gRPC Python answers a deserialiser exception with INTERNAL; a client sending bad bytes is the
    client's error, so the handlers turn `_MALFORMED` into INVALID_ARGUMENT.
    """

    def parse(data: bytes) -> Any:
        try:
            return message.FromString(data)
        except (DecodeError, ValueError, TypeError):
            return _MALFORMED

    return parse


def _bad_request(context: grpc.ServicerContext, message: str) -> None:
    context.abort(grpc.StatusCode.INVALID_ARGUMENT, message)


class _WeightServicer:
    def __init__(self, publisher: WeightPublisher, status_fn: Callable[[], LearnerStatus] | None) -> None:
        self.pub = publisher
        self.status_fn = status_fn

    def get_weights(self, request: pb.GetWeightsRequest | _Malformed, context: grpc.ServicerContext) -> bytes:
        if isinstance(request, _Malformed):
            _bad_request(context, "GetWeightsRequest does not parse")
            raise AssertionError  # abort raises; keeps type checkers right
        if request.min_version < 0:
            _bad_request(context, f"min_version must be >= 0, got {request.min_version}")
        snap = self.pub.snapshot()
        if snap is None:
            context.abort(grpc.StatusCode.UNAVAILABLE, "no weights published yet; retry later")
            raise AssertionError
        return snap.response

    def watch_weights(
        self, request: pb.WatchRequest | _Malformed, context: grpc.ServicerContext
    ) -> Iterator[pb.WeightsVersion]:
        if isinstance(request, _Malformed):
            _bad_request(context, "WatchRequest does not parse")
            return
        if request.after_version < 0:
            _bad_request(context, f"after_version must be >= 0, got {request.after_version}")
        context.add_callback(self.pub.wake)
        last = request.after_version
        while context.is_active():
            snap = self.pub.wait_newer(last, WATCH_POLL_S)
            if snap is None:
                if self.pub.closed:
                    return
                continue
            last = snap.version
            yield pb.WeightsVersion(
                version=snap.version, learner_step=snap.learner_step, publisher_id=snap.publisher_id
            )

    def get_status(self, request: pb.StatusRequest | _Malformed, context: grpc.ServicerContext) -> pb.Status:
        if isinstance(request, _Malformed):
            _bad_request(context, "StatusRequest does not parse")
        snap = self.pub.snapshot()
        extra: LearnerStatus = {}
        if self.status_fn is not None:
            try:
                extra = self.status_fn()
            except Exception as exc:
                log.exception("status_fn failed")
                context.abort(grpc.StatusCode.INTERNAL, f"status_fn failed: {type(exc).__name__}")
        return pb.Status(
            version=self.pub.version,
            learner_step=snap.learner_step if snap is not None else 0,
            env_steps=int(extra.get("env_steps", 0)),
            replay_size=int(extra.get("replay_size", 0)),
            updates_per_s=float(extra.get("updates_per_s", 0.0)),
            task=str(extra.get("task", "")),
            meta=str(extra.get("meta", "")),
            publisher_id=self.pub.publisher_id,
        )

    def generic_handler(self) -> grpc.GenericRpcHandler:
        return grpc.method_handlers_generic_handler(
            SERVICE_NAME,
            {
                "GetWeights": grpc.unary_unary_rpc_method_handler(
                    self.get_weights,
                    request_deserializer=_lenient(pb.GetWeightsRequest),
                    response_serializer=None,  # the handler returns the prepared bytes
                ),
                "WatchWeights": grpc.unary_stream_rpc_method_handler(
                    self.watch_weights,
                    request_deserializer=_lenient(pb.WatchRequest),
                    response_serializer=pb.WeightsVersion.SerializeToString,
                ),
                "GetStatus": grpc.unary_unary_rpc_method_handler(
                    self.get_status,
                    request_deserializer=_lenient(pb.StatusRequest),
                    response_serializer=pb.Status.SerializeToString,
                ),
            },
        )


def _is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def server_options(max_message_bytes: int = MAX_MESSAGE_BYTES) -> list[tuple[str, Any]]:
    """Channel options of the weight server: message limits, keepalive, no SO_REUSEPORT.

    SO_REUSEPORT is off so that binding a port another server holds fails instead of silently
    sharing it. Keepalive pings every 30 s detect dead watchers; clients may ping every 20 s.
    """
    return [
        ("grpc.max_send_message_length", max_message_bytes),
        ("grpc.max_receive_message_length", MAX_REQUEST_BYTES),
        ("grpc.so_reuseport", 0),
        ("grpc.keepalive_time_ms", 30_000),
        ("grpc.keepalive_timeout_ms", 10_000),
        ("grpc.keepalive_permit_without_calls", 1),
        ("grpc.http2.min_ping_interval_without_data_ms", 20_000),
        ("grpc.http2.max_pings_without_data", 0),
    ]


def serve_weights(
    publisher: WeightPublisher,
    host: str = "127.0.0.1",
    port: int = 0,
    token: str | None = None,
    tls: ServerTLS | None = None,
    status_fn: Callable[[], LearnerStatus] | None = None,
    *,
    max_workers: int = 32,
    reflection: bool = True,
) -> tuple[grpc.Server, int]:
    """Start a gRPC server with WeightService, grpc.health.v1 and (optionally) reflection.

    host: interface to bind (default loopback only; "0.0.0.0" / "[::]" for every interface).
    port: TCP port, 0 = let the OS pick a free one. Returns (running server, bound port).
    token: required bearer token; None reads `$SILO_GRPC_TOKEN`, "" disables authentication.
        Health checks stay open; reflection and WeightService need the token.
    tls: server certificate and key (and optional client CA for mutual TLS); None = plaintext.
    status_fn: called per GetStatus for the learner counters (must be thread-safe and fast).

    Health: "" is SERVING while the server runs; "silo.v1.WeightService" is NOT_SERVING until the
    first publish, then SERVING (a readiness signal). Stop with `server.stop(grace_s)`.
    Raises RuntimeError if the address cannot be bound.
    """
    from grpc_health.v1 import health, health_pb2, health_pb2_grpc

    secret = resolve_token(token)
    interceptors = [TokenAuthInterceptor(secret)] if secret else []
    if secret and tls is None and not _is_loopback(host):
        log.warning("serving weights on %s with a bearer token over plaintext; use TLS outside localhost", host)
    server = grpc.server(
        ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="silo-weights"),
        interceptors=interceptors,
        options=server_options(publisher.max_message_bytes),
    )
    servicer = _WeightServicer(publisher, status_fn)
    server.add_generic_rpc_handlers((servicer.generic_handler(),))

    health_servicer = health.HealthServicer(experimental_non_blocking=True)
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    serving, not_serving = health_pb2.HealthCheckResponse.SERVING, health_pb2.HealthCheckResponse.NOT_SERVING
    health_servicer.set("", serving)
    health_servicer.set(SERVICE_NAME, serving if publisher.snapshot() is not None else not_serving)
    servicer_ref = weakref.ref(health_servicer)

    def mark_ready(_snap: Snapshot) -> None:  # weak, so a stopped and dropped server is not kept alive
        hs = servicer_ref()
        if hs is None:
            publisher.remove_listener(mark_ready)
        else:
            hs.set(SERVICE_NAME, serving)

    publisher.add_listener(mark_ready)

    if reflection:
        from grpc_reflection.v1alpha import reflection as grpc_reflection

        grpc_reflection.enable_server_reflection(
            (SERVICE_NAME, health.SERVICE_NAME, grpc_reflection.SERVICE_NAME), server
        )

    address = f"[{host}]:{port}" if ":" in host and not host.startswith("[") else f"{host}:{port}"
    try:
        bound = server.add_secure_port(address, tls.credentials()) if tls else server.add_insecure_port(address)
    except RuntimeError as exc:
        raise RuntimeError(f"cannot bind the weight server to {address}: {exc}") from exc
    if bound == 0:
        raise RuntimeError(f"cannot bind the weight server to {address}")
    server.start()
    log.info("weight server on %s (port %d, auth=%s, tls=%s)", host, bound, bool(secret), tls is not None)
    return server, bound
