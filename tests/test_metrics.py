"""silo.metrics: Prometheus naming and types scraped over real HTTP, TensorBoard files."""

from __future__ import annotations

import math
import time
import urllib.request
from pathlib import Path

import pytest
from prometheus_client.parser import text_string_to_metric_families

from silo.metrics import (
    MetricsWriter,
    PrometheusWriter,
    TensorBoardWriter,
    prometheus_name,
    serve_metrics,
    stop_metrics,
)

pytestmark = pytest.mark.timeout(60)


def scrape(port: int) -> dict[str, tuple[str, dict[str, float]]]:
    """{family name: (type, {sample name + labels: value})} from http://127.0.0.1:port/metrics."""
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5) as resp:
        assert resp.status == 200
        text = resp.read().decode()
    out: dict[str, tuple[str, dict[str, float]]] = {}
    for fam in text_string_to_metric_families(text):
        samples = {s.name + "".join(f"{{{k}={v}}}" for k, v in sorted(s.labels.items())): s.value for s in fam.samples}
        out[fam.name] = (fam.type, samples)
    return out


def test_names() -> None:
    assert prometheus_name("rollout/env_steps") == "silo_rollout_env_steps"
    assert prometheus_name("actor/env step-seconds.p50") == "silo_actor_env_step_seconds_p50"
    assert prometheus_name("x", namespace="") == "x"
    with pytest.raises(ValueError):
        prometheus_name("//")


def test_prometheus_scraped_over_http() -> None:
    prom = PrometheusWriter()
    port = serve_metrics(prom.registry, port=0)
    try:
        assert port > 0
        prom.scalars(100, {"rollout/env_steps_total": 100, "learner/q_loss": 0.5, "rollout/success": 1})
        prom.scalars(250, {"rollout/env_steps_total": 250, "learner/q_loss": 0.25})
        prom.scalars(260, {"rollout/env_steps_total": 240})  # went down: re-baselined, never decremented
        prom.scalars(300, {"rollout/env_steps_total": 300})
        for _ in range(3):
            with prom.timer("actor/env_step_seconds"):
                time.sleep(0.002)
        prom.observe("actor/env_step_seconds", 20.0)
        fams = scrape(port)

        kind, samples = fams["silo_rollout_env_steps"]
        assert kind == "counter" and samples["silo_rollout_env_steps_total"] == 310  # 250 + (300 - 240)
        assert fams["silo_learner_q_loss"] == ("gauge", {"silo_learner_q_loss": 0.25})
        assert fams["silo_rollout_success"] == ("gauge", {"silo_rollout_success": 1.0})

        kind, samples = fams["silo_actor_env_step_seconds"]
        assert kind == "histogram"
        assert samples["silo_actor_env_step_seconds_count"] == 4
        assert 20.006 <= samples["silo_actor_env_step_seconds_sum"] < 21
        assert samples["silo_actor_env_step_seconds_bucket{le=0.001}"] == 0
        assert samples["silo_actor_env_step_seconds_bucket{le=0.5}"] == 3
        assert samples["silo_actor_env_step_seconds_bucket{le=+Inf}"] == 4
    finally:
        stop_metrics(port)
    with pytest.raises(OSError):
        urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=2)


def test_registries_are_separate_and_collisions_fail() -> None:
    a, b = PrometheusWriter(), PrometheusWriter()
    a.scalars(0, {"learner/loss": 1.0})
    b.scalars(0, {"learner/loss": 2.0})  # same name, own registry: fine
    assert a.registry.get_sample_value("silo_learner_loss") == 1.0
    assert b.registry.get_sample_value("silo_learner_loss") == 2.0
    with pytest.raises(ValueError, match="both map to"):
        a.scalars(0, {"learner.loss": 3.0})
    a.scalars(0, {"x_total": 1.0})
    with pytest.raises(ValueError, match="collides"):
        a.scalars(0, {"x": 1.0})  # gauge silo_x vs counter family silo_x
    a.scalars(0, {"learner/nan": math.nan, "y_total": math.inf})
    assert math.isnan(a.registry.get_sample_value("silo_learner_nan") or 0.0)
    assert a.registry.get_sample_value("silo_y_total") == 0.0


def test_writers_are_metrics_writers() -> None:
    assert isinstance(PrometheusWriter(), MetricsWriter)


def test_tensorboard_writer(tmp_path: Path) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = TensorBoardWriter(tmp_path / "tb")
    assert isinstance(tb, MetricsWriter)
    tb.scalars(10, {"rollout/success": 0.5})
    tb.scalars(20, {"rollout/success": 0.75})
    tb.close()
    acc = EventAccumulator(str(tmp_path / "tb"))
    acc.Reload()
    assert [(e.step, e.value) for e in acc.Scalars("rollout/success")] == [(10, 0.5), (20, 0.75)]
