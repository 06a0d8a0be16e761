"""One metrics interface for every SILO process, with TensorBoard and Prometheus back ends.

Runners write namespaced scalars (`"rollout/env_steps"`, `"learner/q_loss"`) to a
`MetricsWriter`; where they go is the writer's business (the KVWriter idea of SB3/CleanRL):

    tb, prom = TensorBoardWriter(run / "tb"), PrometheusWriter()
    port = serve_metrics(prom.registry, port=9100)
    prom.scalars(step, {"rollout/env_steps_total": env_steps, "learner/q_loss": loss})
    with prom.timer("actor/env_step_seconds"):
        env.step(action)

Prometheus naming: `<namespace>_<key>` with every character outside [a-zA-Z0-9_] replaced by
"_" (`rollout/env_steps` -> `silo_rollout_env_steps`). Keys ending in `_total` are counters:
the value written is the cumulative total and the counter is incremented by the difference to
the previous value (a decrease, e.g. a restarted count, re-baselines without decrementing).
Every other key is a gauge set to the value. Each `PrometheusWriter` has its own
`CollectorRegistry`, so tests and several writers in one process never collide.
"""

from __future__ import annotations

import logging
import math
import re
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, start_http_server

log = logging.getLogger(__name__)

DEFAULT_NAMESPACE = "silo"

STEP_SECONDS_BUCKETS: tuple[float, ...] = (
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0,
)  # fmt: skip
"""Histogram buckets (seconds) for per-step timings: 100 µs to 10 s."""

_INVALID = re.compile(r"[^a-zA-Z0-9_]")


@runtime_checkable
class MetricsWriter(Protocol):
    """Receives namespaced scalars. `step` is the x axis (env steps or learner updates)."""

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        """Record `values` at `step`; keys are "section/name" strings."""
        ...

    def close(self) -> None:
        """Flush and release resources; the writer is not used afterwards."""
        ...


def prometheus_name(key: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """Metric name of `key`: `rollout/env_steps` -> `silo_rollout_env_steps` (ValueError if empty)."""
    body = _INVALID.sub("_", key.strip())
    if not body.strip("_"):
        raise ValueError(f"metric key {key!r} has no usable characters")
    return f"{namespace}_{body}" if namespace else (body if not body[0].isdigit() else f"_{body}")


class TensorBoardWriter:
    """Scalars to TensorBoard event files in `log_dir` (`torch.utils.tensorboard`)."""

    def __init__(self, log_dir: Path | str, flush_secs: int = 30) -> None:
        from torch.utils.tensorboard import SummaryWriter  # heavy import; only when used

        self.log_dir = Path(log_dir)
        self._tb = SummaryWriter(str(self.log_dir), flush_secs=flush_secs)

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        for key, value in values.items():
            self._tb.add_scalar(key, float(value), step)

    def flush(self) -> None:
        self._tb.flush()

    def close(self) -> None:
        self._tb.close()


class Histograms:
    """Prometheus histograms by key, created on first use in `registry` (e.g. step timings).

    `timer(key)` is a context manager that observes the elapsed wall time in seconds
    (`time.perf_counter`); name timing keys `..._seconds`.
    """

    def __init__(
        self,
        registry: CollectorRegistry,
        namespace: str = DEFAULT_NAMESPACE,
        buckets: Sequence[float] = STEP_SECONDS_BUCKETS,
    ) -> None:
        self.registry = registry
        self.namespace = namespace
        self.buckets = tuple(buckets)
        self._lock = threading.Lock()
        self._hists: dict[str, Histogram] = {}

    def histogram(self, key: str) -> Histogram:
        with self._lock:
            hist = self._hists.get(key)
            if hist is None:
                name = prometheus_name(key, self.namespace)
                try:
                    hist = Histogram(name, f"silo {key}", registry=self.registry, buckets=self.buckets)
                except ValueError as exc:
                    raise ValueError(f"metric key {key!r} -> {name} collides with another metric: {exc}") from exc
                self._hists[key] = hist
            return hist

    def observe(self, key: str, value: float) -> None:
        self.histogram(key).observe(value)

    @contextmanager
    def timer(self, key: str) -> Iterator[None]:
        hist = self.histogram(key)
        start = time.perf_counter()
        try:
            yield
        finally:
            hist.observe(time.perf_counter() - start)


class PrometheusWriter:
    """Scalars as Prometheus gauges / counters (see the module docstring) in its own registry.

    `step` is not exported (Prometheus stamps samples with scrape time). Non-finite values set
    gauges to NaN/inf as given and are skipped for counters. Two keys that map to the same
    metric name raise ValueError. Thread-safe.
    """

    def __init__(self, registry: CollectorRegistry | None = None, namespace: str = DEFAULT_NAMESPACE) -> None:
        self.registry = registry if registry is not None else CollectorRegistry(auto_describe=True)
        self.namespace = namespace
        self.histograms = Histograms(self.registry, namespace)
        self._lock = threading.Lock()
        self._gauges: dict[str, Gauge] = {}
        self._counters: dict[str, Counter] = {}
        self._last: dict[str, float] = {}
        self._names: dict[str, str] = {}

    def _claim(self, key: str) -> str:
        name = prometheus_name(key, self.namespace)
        owner = self._names.setdefault(name, key)
        if owner != key:
            raise ValueError(f"metric keys {owner!r} and {key!r} both map to {name}")
        return name

    def _metric(self, key: str) -> Gauge | Counter:
        metric: Gauge | Counter | None = self._counters.get(key) or self._gauges.get(key)
        if metric is not None:
            return metric
        name = self._claim(key)
        try:
            if key.endswith("_total"):
                metric = self._counters[key] = Counter(name, f"silo {key}", registry=self.registry)
            else:
                metric = self._gauges[key] = Gauge(name, f"silo {key}", registry=self.registry)
        except ValueError as exc:  # duplicated timeseries in the registry
            del self._names[name]
            raise ValueError(f"metric key {key!r} -> {name} collides with another metric: {exc}") from exc
        return metric

    def scalars(self, step: int, values: Mapping[str, float]) -> None:
        with self._lock:
            for key, raw in values.items():
                value = float(raw)
                metric = self._metric(key)
                if isinstance(metric, Counter):
                    if not math.isfinite(value):
                        continue
                    delta = value - self._last.get(key, 0.0)
                    if delta < 0:
                        log.warning("counter %s went down (%s -> %s); re-baselining", key, self._last[key], value)
                    else:
                        metric.inc(delta)
                    self._last[key] = value
                else:
                    metric.set(value)

    def timer(self, key: str) -> Any:
        """`Histograms.timer` on this writer's registry."""
        return self.histograms.timer(key)

    def observe(self, key: str, value: float) -> None:
        self.histograms.observe(key, value)

    def close(self) -> None:
        """Nothing to flush (metrics are pulled); kept for the protocol."""


_SERVERS: dict[int, Any] = {}
_SERVERS_LOCK = threading.Lock()


def serve_metrics(registry: CollectorRegistry, port: int = 0, host: str = "127.0.0.1") -> int:
    """Serve `registry` at http://host:port/metrics in a daemon thread; returns the bound port.

    port 0 lets the OS pick a free one. Default host is loopback only. `stop_metrics(port)`
    shuts the server down. Raises OSError if the address cannot be bound.
    """
    result = start_http_server(port, addr=host, registry=registry)
    if result is None:  # prometheus_client < 0.17 returns nothing
        if port == 0:
            raise RuntimeError("prometheus_client >= 0.17 is needed for port 0")
        return port
    server, _thread = result
    bound = int(server.server_address[1])
    with _SERVERS_LOCK:
        _SERVERS[bound] = server
    return bound


def stop_metrics(port: int) -> None:
    """Shut down the metrics server `serve_metrics` started on `port` (no-op if none)."""
    with _SERVERS_LOCK:
        server = _SERVERS.pop(port, None)
    if server is not None:
        server.shutdown()
        server.server_close()
