"""The weight service over real gRPC on localhost sockets: contract, auth, TLS, reconnects."""

from __future__ import annotations

import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_proto.py")], check=True)  # no-op when up to date

import grpc  # noqa: E402
from grpc_health.v1 import health_pb2, health_pb2_grpc  # noqa: E402
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc  # noqa: E402

from silo.distributed.auth import TOKEN_ENV, ServerTLS  # noqa: E402
from silo.distributed.weights_client import WeightClient, WeightSubscriber  # noqa: E402
from silo.distributed.weights_service import SERVICE_NAME, WeightPublisher, serve_weights  # noqa: E402

pytestmark = pytest.mark.timeout(60)


def make_agent(seed: int):  # type: ignore[no-untyped-def]
    from silo.agent import SiloAgent
    from silo.config import TrainConfig

    return SiloAgent(TrainConfig(seed=seed, replay_episodes=10), 21, 2, 50)


def odd_weights(seed: int) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "low.actor.w": torch.randn(7, 5, generator=g),
        "low.actor.f64": torch.randn(3, generator=g, dtype=torch.float64),
        "meta.q.count": torch.tensor(12345678901, dtype=torch.int64),
        "meta.q.mask": torch.tensor([True, False, True]),
        "meta.q.bf16": torch.randn(4, generator=g).to(torch.bfloat16),
        "meta.q.t": torch.randn(4, 6, generator=g).t(),  # non-contiguous
    }


def assert_same(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, k
        assert torch.equal(a[k], b[k]), k


@pytest.fixture
def pub() -> WeightPublisher:
    return WeightPublisher(config_json='{"task": "obstacle-push"}')


@pytest.fixture
def served(pub: WeightPublisher) -> Iterator[tuple[WeightPublisher, int]]:
    server, port = serve_weights(pub, token="")
    yield pub, port
    server.stop(None)


@pytest.fixture
def client(served: tuple[WeightPublisher, int]) -> Iterator[WeightClient]:
    c = WeightClient(f"127.0.0.1:{served[1]}", token="")
    yield c
    c.close()


def code_of(fn) -> grpc.StatusCode:  # type: ignore[no-untyped-def]
    with pytest.raises(grpc.RpcError) as info:
        fn()
    return info.value.code()  # type: ignore[attr-defined]


# -- contract ----------------------------------------------------------------------------------
def test_roundtrip_real_and_odd_tensors_exact(served, client) -> None:  # type: ignore[no-untyped-def]
    pub, _ = served
    real = make_agent(0).inference_weights()
    assert "meta.q.inputs.obs_norm.mean" in real  # normaliser buffers travel too
    assert pub.publish(real, learner_step=7) == 1
    got = client.fetch()
    assert (got.version, got.learner_step, got.config_json) == (1, 7, '{"task": "obstacle-push"}')
    assert got.publisher_id == pub.publisher_id
    assert_same(got.weights, real)
    other = make_agent(1)
    other.load_weights(got.weights, strict=False)
    assert_same(other.inference_weights(), real)
    odd = odd_weights(0)
    assert pub.publish(odd, learner_step=8) == 2
    version, weights = client.get(min_version=100)  # advisory: the latest comes back anyway
    assert version == 2
    assert_same(weights, {k: v.contiguous() for k, v in odd.items()})
    assert pub.latest()[0] == 2 and torch.equal(pub.latest()[1]["meta.q.count"], odd["meta.q.count"])


def test_unavailable_before_publish_and_readiness(served, client) -> None:  # type: ignore[no-untyped-def]
    pub, _ = served
    assert code_of(client.get) == grpc.StatusCode.UNAVAILABLE
    health = health_pb2_grpc.HealthStub(client.channel)
    check = lambda name: health.Check(health_pb2.HealthCheckRequest(service=name), timeout=5).status
    assert check("") == health_pb2.HealthCheckResponse.SERVING
    assert check(SERVICE_NAME) == health_pb2.HealthCheckResponse.NOT_SERVING
    st = client.status()
    assert (st.version, st.learner_step) == (0, 0)
    pub.publish(odd_weights(1), 3)
    assert check(SERVICE_NAME) == health_pb2.HealthCheckResponse.SERVING
    assert code_of(lambda: health.Check(health_pb2.HealthCheckRequest(service="nope"), timeout=5)) == (
        grpc.StatusCode.NOT_FOUND
    )


def test_status_fn(pub) -> None:  # type: ignore[no-untyped-def]
    info = {"env_steps": 5000, "replay_size": 100, "updates_per_s": 123.5, "task": "pick-and-place", "meta": "learned"}
    server, port = serve_weights(pub, token="", status_fn=lambda: info)  # type: ignore[arg-type,return-value]
    try:
        pub.publish(odd_weights(0), 42)
        with WeightClient(f"127.0.0.1:{port}", token="") as c:
            st = c.status()
        assert (st.version, st.learner_step, st.env_steps, st.replay_size) == (1, 42, 5000, 100)
        assert (st.updates_per_s, st.task, st.meta) == (123.5, "pick-and-place", "learned")
    finally:
        server.stop(None)


def test_watch_in_order_immediate_and_coalesced(served, client) -> None:  # type: ignore[no-untyped-def]
    pub, _ = served
    pub.publish(odd_weights(0), 0)
    stream = client.watch(after_version=0)
    assert next(stream) == 1  # latest > after_version: sent at once
    for expected in range(2, 6):  # lockstep: every version arrives, in order
        pub.publish(odd_weights(expected), expected)
        assert next(stream) == expected
    stream.close()

    infos = client.watch_info(after_version=5)
    for i in range(20):  # a burst: strictly increasing, ends at the latest
        pub.publish(odd_weights(i), 100 + i)
    seen = [next(infos)]
    while seen[-1].version < 25:
        seen.append(next(infos))
    versions = [s.version for s in seen]
    assert versions == sorted(set(versions)) and versions[-1] == 25 and seen[-1].learner_step == 119
    infos.close()


def test_watch_waits_when_after_version_is_ahead(served, client) -> None:  # type: ignore[no-untyped-def]
    pub, _ = served
    pub.publish(odd_weights(0), 0)
    got: list[int] = []
    stream = client.watch(after_version=2)
    t = threading.Thread(target=lambda: got.append(next(stream)), daemon=True)
    t.start()
    pub.publish(odd_weights(1), 1)  # version 2: not after 2
    assert got == []
    pub.publish(odd_weights(2), 2)
    t.join(5)
    assert got == [3]  # the stream's first message: version 2 was never sent, however long it waited
    stream.close()


def test_reflection_lists_service(served, client) -> None:  # type: ignore[no-untyped-def]
    stub = reflection_pb2_grpc.ServerReflectionStub(client.channel)
    replies = stub.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]), timeout=5)
    names = {s.name for r in replies for s in r.list_services_response.service}
    assert {SERVICE_NAME, "grpc.health.v1.Health"} <= names


# -- validation --------------------------------------------------------------------------------
def test_negative_versions_invalid_argument(served, client) -> None:  # type: ignore[no-untyped-def]
    served[0].publish(odd_weights(0), 0)
    assert code_of(lambda: client.get(min_version=-1)) == grpc.StatusCode.INVALID_ARGUMENT
    assert code_of(lambda: next(client.watch(after_version=-3))) == grpc.StatusCode.INVALID_ARGUMENT
    with pytest.raises(grpc.RpcError) as info:
        client.get(min_version=-1)
    assert "min_version must be >= 0" in info.value.details()  # type: ignore[attr-defined]


def test_malformed_request_bytes_invalid_argument(served, client) -> None:  # type: ignore[no-untyped-def]
    served[0].publish(odd_weights(0), 0)
    garbage = b"\xff\xff\xff\xff\xff"
    unary = client.channel.unary_unary(
        "/silo.v1.WeightService/GetWeights", request_serializer=None, response_deserializer=None
    )
    assert code_of(lambda: unary(garbage, timeout=5)) == grpc.StatusCode.INVALID_ARGUMENT
    stream = client.channel.unary_stream(
        "/silo.v1.WeightService/WatchWeights", request_serializer=None, response_deserializer=None
    )
    assert code_of(lambda: next(stream(garbage, timeout=5))) == grpc.StatusCode.INVALID_ARGUMENT
    status = client.channel.unary_unary("/silo.v1.WeightService/GetStatus")
    assert code_of(lambda: status(garbage, timeout=5)) == grpc.StatusCode.INVALID_ARGUMENT
    assert unary(b"", timeout=5)  # empty bytes = default request: fine


def test_publisher_rejects_bad_input() -> None:
    pub = WeightPublisher(max_message_bytes=10_000)
    with pytest.raises(ValueError, match="max_message_bytes"):
        pub.publish({"w": torch.zeros(10_000)}, 0)
    with pytest.raises(ValueError, match="learner_step"):
        pub.publish({"w": torch.zeros(1)}, -1)
    with pytest.raises(ValueError, match="JSON"):
        WeightPublisher(config_json="{nope")
    assert pub.version == 0 and pub.snapshot() is None
    pub.close()
    with pytest.raises(RuntimeError):
        pub.publish({"w": torch.zeros(1)}, 0)


def test_port_in_use_fails(served) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(RuntimeError, match="bind"):
        serve_weights(WeightPublisher(), port=served[1], token="")


# -- auth and TLS ------------------------------------------------------------------------------
def test_token_auth(pub) -> None:  # type: ignore[no-untyped-def]
    server, port = serve_weights(pub, token="s3cret")
    target = f"127.0.0.1:{port}"
    try:
        pub.publish(odd_weights(0), 0)
        for token in ("", "wrong"):
            with WeightClient(target, token=token) as c:
                assert code_of(c.get) == grpc.StatusCode.UNAUTHENTICATED
                assert code_of(c.status) == grpc.StatusCode.UNAUTHENTICATED
                assert code_of(lambda c=c: next(c.watch())) == grpc.StatusCode.UNAUTHENTICATED
                raw = c.channel.unary_unary("/silo.v1.WeightService/GetWeights")
                assert code_of(lambda raw=raw: raw(b"\xff\xff", timeout=5)) == grpc.StatusCode.UNAUTHENTICATED
                refl = reflection_pb2_grpc.ServerReflectionStub(c.channel)
                req = reflection_pb2.ServerReflectionRequest(list_services="")
                assert code_of(lambda refl=refl, req=req: list(refl.ServerReflectionInfo(iter([req]), timeout=5))) == (
                    grpc.StatusCode.UNAUTHENTICATED
                )
                health = health_pb2_grpc.HealthStub(c.channel)  # health stays open
                assert health.Check(health_pb2.HealthCheckRequest(), timeout=5).status == 1
        with WeightClient(target, token="s3cret") as c:
            assert c.get()[0] == 1 and c.status().version == 1 and next(c.watch()) == 1
    finally:
        server.stop(None)


def test_token_from_env(pub, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv(TOKEN_ENV, "from-env")
    server, port = serve_weights(pub)
    try:
        pub.publish(odd_weights(0), 0)
        with WeightClient(f"127.0.0.1:{port}") as c:
            assert c.get()[0] == 1
        with WeightClient(f"127.0.0.1:{port}", token="") as c:
            assert code_of(c.get) == grpc.StatusCode.UNAUTHENTICATED
    finally:
        server.stop(None)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI to make a certificate")
def test_tls_with_token(pub, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", str(key), "-out", str(cert), "-days", "1", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
        check=True, capture_output=True,
    )  # fmt: skip
    server, port = serve_weights(pub, token="tls-token", tls=ServerTLS(cert, key))
    try:
        pub.publish(odd_weights(0), 0)
        with WeightClient(f"localhost:{port}", token="tls-token", root_cert=cert) as c:
            assert c.get()[0] == 1
        with WeightClient(f"localhost:{port}", token="tls-token") as c:  # plaintext to a TLS port
            assert code_of(lambda: c.get(timeout_s=2)) == grpc.StatusCode.UNAVAILABLE
    finally:
        server.stop(None)


# -- subscriber ----------------------------------------------------------------------------------
def test_subscriber_updates_on_watch_and_every_k(served, client) -> None:  # type: ignore[no-untyped-def]
    pub, _ = served
    applied: list[int] = []
    sub = WeightSubscriber(client, lambda v, w: applied.append(v)).start()
    try:
        assert sub.maybe_update() is False and sub.fetches == 0  # nothing published: no fetch
        pub.publish(odd_weights(0), 0)
        assert sub.wait_for_version(1, 5) and sub.lag == 1
        assert sub.maybe_update() is True and applied == [1] and sub.lag == 0
        assert [sub.maybe_update() for _ in range(5)] == [False] * 5 and sub.fetches == 1  # cheap: no RPC
        pub.publish(odd_weights(1), 1)
        pub.publish(odd_weights(2), 2)
        assert sub.wait_for_version(3, 5) and sub.lag == 2
        assert sub.maybe_update() and applied == [1, 3] and sub.applied_version == 3
        fetches = sub.fetches
        assert [sub.maybe_update(every_k_episodes=3) for _ in range(6)] == [False] * 6  # polls, same version
        assert sub.fetches == fetches + 2
    finally:
        sub.close()
    assert sub._thread is not None and not sub._thread.is_alive()


def test_subscriber_reconnects_after_server_restart_same_port() -> None:
    pub1 = WeightPublisher()
    server, port = serve_weights(pub1, token="")
    applied: list[tuple[int, dict[str, torch.Tensor]]] = []
    client = WeightClient(f"127.0.0.1:{port}", token="")
    sub = WeightSubscriber(client, lambda v, w: applied.append((v, w)), backoff_initial_s=0.05, backoff_max_s=0.2)
    sub.start()
    try:
        pub1.publish(odd_weights(0), 10)
        assert sub.wait_for_version(1, 5) and sub.maybe_update()
        server.stop(None).wait(5)
        assert sub.maybe_update(every_k_episodes=1) is False and sub.fetch_errors == 1  # down: keeps weights
        deadline = time.monotonic() + 10
        while sub.connected and time.monotonic() < deadline:  # the watch notices and starts backing off
            time.sleep(0.02)
        assert not sub.connected and sub.stream_errors >= 1

        pub2 = WeightPublisher()  # a restarted learner: new publisher id, versions from 1 again
        new = odd_weights(99)
        pub2.publish(new, 20)
        server, port2 = serve_weights(pub2, port=port, token="")
        assert port2 == port
        deadline = time.monotonic() + 10
        while not sub.pending() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert sub.pending() and sub.lag == 1 and sub.reconnects >= 1
        assert sub.maybe_update() is True
        version, weights = applied[-1]
        assert version == 1 and len(applied) == 2
        assert_same(weights, {k: v.contiguous() for k, v in new.items()})
        pub2.publish(odd_weights(5), 21)
        assert sub.wait_for_version(2, 5) and sub.maybe_update() and applied[-1][0] == 2
    finally:
        sub.close()
        client.close()
        server.stop(None)
