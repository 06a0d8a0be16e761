"""Prometheus exporter of the Redis replay's server-side statistics (read at scrape time).

Metrics (prefix `silo_replay_`), all read from Redis when Prometheus scrapes:

- counters `episodes_total`, `env_steps_total`, `bytes_total` (encoded field bytes),
  `trimmed_total`, `duplicates_total`, `stale_total`: the `p:stats` hash (all writers together);
- gauges `stored_episodes` (stream length), `unconsumed_episodes` (stored episodes the learner
  has not mirrored yet, from `p:ctl:learner consumed_n`), `redis_used_memory_bytes`,
  `redis_aof_enabled`, `redis_aof_last_write_ok`, `redis_connected_clients`;
- counter `silo_restarts_total{process=...}`: the run's processes restarted after they died
  (`p:ctl:restarts`: redis, learner, actor, evaluator, meta_worker);
- `up` (1 if Redis answered this scrape, else 0; the other metrics are then absent).

    python -m silo.distributed.replay_metrics --redis-url redis://redis:6379/0 --port 9101

Password from --redis-password / $SILO_REDIS_PASSWORD.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Iterator
from typing import Any

import redis
from prometheus_client import CollectorRegistry
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric

from silo.distributed.replay_redis import DEFAULT_URL, ReplayKeys, connect
from silo.metrics import serve_metrics

log = logging.getLogger(__name__)

_COUNTERS = {
    "episodes": "Episodes ever stored in the replay",
    "env_steps": "Environment steps of the stored episodes",
    "bytes": "Encoded bytes of the stored episodes",
    "trimmed": "Episodes trimmed away at capacity",
    "duplicates": "Inserts refused as already stored (retries)",
    "stale": "Inserts refused as older than the trimmed window",
}


class ReplayStatsCollector:
    """A Prometheus collector reading the replay's stats from Redis on every scrape.

    `client` should have a short socket timeout (a scrape must not hang: the default
    `connect` retries are turned off here by using `retries=0` in `serve_replay_metrics`).
    """

    def __init__(self, client: redis.Redis, key_prefix: str = "silo") -> None:
        self.r = client
        self.keys = ReplayKeys(key_prefix)
        self.learner_key = f"{key_prefix}:ctl:learner"
        self.restarts_key = f"{key_prefix}:ctl:restarts"

    def collect(self) -> Iterator[Metric]:
        up = GaugeMetricFamily("silo_replay_up", "1 if Redis answered this scrape")
        try:
            pipe = self.r.pipeline(transaction=False)
            pipe.hgetall(self.keys.stats)
            pipe.xlen(self.keys.stream)
            pipe.hget(self.learner_key, "consumed_n")
            pipe.hgetall(self.restarts_key)
            stats, stored, consumed, restarts = pipe.execute()
            info: dict[str, Any] = self.r.info()
        except redis.RedisError as exc:
            log.warning("replay stats scrape failed: %s", exc)
            up.add_metric([], 0.0)
            yield up
            return
        up.add_metric([], 1.0)
        yield up
        for name, doc in _COUNTERS.items():
            c = CounterMetricFamily(f"silo_replay_{name}", doc)
            c.add_metric([], float(stats.get(name.encode(), 0) or 0))
            yield c
        episodes = float(stats.get(b"episodes", 0) or 0)
        gauges = {
            "stored_episodes": ("Episodes the stream holds now", float(stored)),
            "unconsumed_episodes": (
                "Stored episodes the learner has not mirrored yet",
                max(0.0, episodes - float(consumed or 0)),
            ),
            "redis_used_memory_bytes": ("Redis used_memory", float(info.get("used_memory", 0))),
            "redis_aof_enabled": ("Redis aof_enabled", float(info.get("aof_enabled", 0))),
            "redis_aof_last_write_ok": (
                "1 if Redis' last AOF write succeeded",
                1.0 if info.get("aof_last_write_status", "ok") == "ok" else 0.0,
            ),
            "redis_connected_clients": ("Redis connected_clients", float(info.get("connected_clients", 0))),
        }
        for name, (doc, value) in gauges.items():
            g = GaugeMetricFamily(f"silo_replay_{name}", doc)
            g.add_metric([], value)
            yield g
        r = CounterMetricFamily("silo_restarts", "Run processes restarted after they died", labels=["process"])
        for kind in ("redis", "learner", "actor", "evaluator", "meta_worker"):
            r.add_metric([kind], float(restarts.get(kind.encode(), 0) or 0))
        yield r


def replay_registry(url: str, password: str | None = None, key_prefix: str = "silo") -> CollectorRegistry:
    """A registry holding only a `ReplayStatsCollector` on a short-timeout, no-retry client."""
    registry = CollectorRegistry(auto_describe=False)
    client = connect(url, password, socket_timeout_s=2.0, retries=0)
    registry.register(ReplayStatsCollector(client, key_prefix))
    return registry


def serve_replay_metrics(
    url: str, password: str | None = None, key_prefix: str = "silo", host: str = "127.0.0.1", port: int = 0
) -> int:
    """Serve the replay stats at http://host:port/metrics (daemon thread); returns the bound port."""
    return serve_metrics(replay_registry(url, password, key_prefix), port=port, host=host)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m silo.distributed.replay_metrics", description=__doc__)
    parser.add_argument("--redis-url", default=DEFAULT_URL)
    parser.add_argument("--redis-password", default=None, help="default: $SILO_REDIS_PASSWORD")
    parser.add_argument("--key-prefix", default="silo")
    parser.add_argument("--host", default="0.0.0.0")
    parser.add_argument("--port", type=int, default=9101)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    port = serve_replay_metrics(args.redis_url, args.redis_password, args.key_prefix, args.host, args.port)
    log.info("replay stats on http://%s:%d/metrics", args.host, port)
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        done.wait()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
