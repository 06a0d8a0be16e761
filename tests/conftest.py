"""Shared fixtures: a real, private `redis-server` per test (no fakes).

`redis_proc` starts `redis-server` on a free 127.0.0.1 port with its data in the test's tmp
dir, AOF on (`appendfsync always`) and a random password, and stops it afterwards; it yields
the `silo.distributed.redis_server.RedisProcess` (for `.kill()`, `.restart()`, `.password`).
`redis_server` yields that server's url (no password in it) and sets SILO_REDIS_PASSWORD for
the test, so `RedisReplayWriter(url)` / `RedisReplayMirror(url)` / `connect(url)` authenticate.
Tests using them are skipped when `redis-server` is not installed.
"""

from __future__ import annotations

import secrets
from collections.abc import Iterator
from pathlib import Path

import pytest

from silo.distributed.redis_server import RedisProcess, redis_server_binary, start_local_redis


@pytest.fixture
def redis_proc(tmp_path: Path) -> Iterator[RedisProcess]:
    if redis_server_binary() is None:
        pytest.skip("redis-server is not installed")
    proc = start_local_redis(dir=tmp_path / "redis", password=secrets.token_hex(16), appendfsync="always")
    try:
        yield proc
    finally:
        proc.stop(timeout_s=10.0)


@pytest.fixture
def redis_server(redis_proc: RedisProcess, monkeypatch: pytest.MonkeyPatch) -> Iterator[str]:
    assert redis_proc.password is not None
    monkeypatch.setenv("SILO_REDIS_PASSWORD", redis_proc.password)
    yield redis_proc.url
