"""gRPC weight-fetch latency: GetWeights of the real inference weights against an empty GetStatus.

Serves `SiloAgent(TrainConfig(), 21, 2, 50).inference_weights()` (low-level actor + meta
Q-network with normalisers) from a `WeightPublisher` over a localhost TCP socket and measures,
from one client in the same process, interleaved call by call after a warm-up:
- status: `WeightClient.status()`, GetStatus (no payload) through the generated stub;
- status_raw: GetStatus with bytes in / bytes out (no client-side protobuf): the round-trip floor;
- weights_rpc: GetWeights, bytes only (no safetensors decode);
- weights_get: `WeightClient.get()`, i.e. GetWeights + `safetensors.torch.load` into tensors.
Also: publish (safetensors serialisation + message build, once per version). Figures are
milliseconds, p50 / p99 / mean. Server and client share this machine's cores, so absolute numbers
depend on load; compare rows of one run. Writes bench/results/grpc_latency.json.

    python bench/grpc_latency.py [--calls 200] [--warmup 20]
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import grpc
import torch

from silo.agent import SiloAgent
from silo.config import TrainConfig
from silo.distributed.weights_client import WeightClient
from silo.distributed.weights_service import WeightPublisher, serve_weights


def percentile(xs: list[float], q: float) -> float:
    """Nearest-rank percentile (q in [0, 100]) of `xs`."""
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, round(q / 100 * len(s) + 0.5) - 1))]


def summary(ms: list[float]) -> dict[str, float]:
    return {
        "p50_ms": round(percentile(ms, 50), 4),
        "p99_ms": round(percentile(ms, 99), 4),
        "mean_ms": round(statistics.fmean(ms), 4),
        "min_ms": round(min(ms), 4),
        "n": len(ms),
    }


def timed(fn: Callable[[], Any]) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=20)
    parser.add_argument("--out", default="bench/results/grpc_latency.json")
    args = parser.parse_args()
    torch.set_num_threads(1)

    weights = SiloAgent(TrainConfig(replay_episodes=10), 21, 2, 50).inference_weights()
    n_params = sum(v.numel() for v in weights.values())
    pub = WeightPublisher(config_json=json.dumps(TrainConfig().to_dict()))
    publish_ms = [timed(lambda: pub.publish(weights, 0)) for _ in range(20)]
    snap = pub.snapshot()
    assert snap is not None
    server, port = serve_weights(pub, token="")
    client = WeightClient(f"127.0.0.1:{port}", token="")
    raw = client.channel.unary_unary("/silo.v1.WeightService/GetWeights")  # bytes in, bytes out
    raw_status = client.channel.unary_unary("/silo.v1.WeightService/GetStatus")
    request = b""  # GetWeightsRequest(min_version=0) and StatusRequest() serialise to no bytes
    calls: dict[str, Callable[[], Any]] = {
        "status": client.status,
        "status_raw": lambda: raw_status(request, timeout=10),
        "weights_rpc": lambda: raw(request, timeout=10),
        "weights_get": client.get,
    }
    try:
        for _ in range(args.warmup):
            for fn in calls.values():
                fn()
        got = client.get()[1]
        assert all(torch.equal(got[k], weights[k]) for k in weights), "roundtrip mismatch"
        ms: dict[str, list[float]] = {k: [] for k in calls}
        for _ in range(args.calls):
            for name, fn in calls.items():  # interleaved so drift hits every row alike
                ms[name].append(timed(fn))
    finally:
        client.close()
        server.stop(None)

    results = {name: summary(v) for name, v in ms.items()}
    results["publish"] = summary(publish_ms)
    out = {
        "bench": "grpc_latency",
        "grpc_version": grpc.__version__,
        "torch_version": torch.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "transport": "TCP 127.0.0.1, plaintext, no token, client and server in one process",
        "weights": {
            "tensors": len(weights),
            "params": n_params,
            "safetensors_bytes": snap.payload_bytes,
            "message_bytes": len(snap.response),
        },
        "calls": args.calls,
        "results": results,
        "weights_get_minus_status_p50_ms": round(results["weights_get"]["p50_ms"] - results["status"]["p50_ms"], 4),
        "weights_rpc_minus_status_raw_p50_ms": round(
            results["weights_rpc"]["p50_ms"] - results["status_raw"]["p50_ms"], 4
        ),
    }
    print(f"weights: {len(weights)} tensors, {n_params} params, {snap.payload_bytes / 1024:.1f} KiB safetensors")
    print(f"{'call':<12} {'p50 ms':>9} {'p99 ms':>9} {'mean ms':>9}")
    for name, r in results.items():
        print(f"{name:<12} {r['p50_ms']:9.3f} {r['p99_ms']:9.3f} {r['mean_ms']:9.3f}")
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
