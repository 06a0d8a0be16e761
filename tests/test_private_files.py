"""State files are private to the user: run folder and checkpoint 0700 with 0600 files, and the
embedded Redis's data dir (AOF folder, AOF files, log) the same, under a permissive umask 022.
Releases (published data) keep ordinary modes. Uses a real redis-server."""

from __future__ import annotations

import os
import secrets
import stat
from collections.abc import Iterator
from pathlib import Path

import pytest

from silo.agent import SiloAgent
from silo.checkpoint import save_checkpoint, save_release
from silo.config import TrainConfig
from silo.distributed.learner_checkpoint import save_learner_checkpoint
from silo.distributed.redis_server import redis_server_binary, start_local_redis
from silo.private_files import make_private_tree


@pytest.fixture(autouse=True)
def permissive_umask() -> Iterator[None]:
    old = os.umask(0o022)  # what most systems default to: new files 0644, folders 0755
    try:
        yield
    finally:
        os.umask(old)


def mode(path: Path) -> int:
    return stat.S_IMODE(os.lstat(path).st_mode)


def assert_private(root: Path) -> list[Path]:
    """Every folder under (and including) `root` 0700, every file 0600; returns the files."""
    assert mode(root) == 0o700, root
    files = []
    for path in root.rglob("*"):
        assert mode(path) == (0o700 if path.is_dir() else 0o600), (path, oct(mode(path)))
        files += [path] if path.is_file() else []
    return files


def agent() -> SiloAgent:
    return SiloAgent(TrainConfig(seed=1), obs_dim=6, act_dim=3, max_len=20)


def test_checkpoints_and_their_run_folder_are_private(tmp_path: Path) -> None:
    run = tmp_path / "run"
    save_checkpoint(agent(), run / "checkpoint", extra={"wall_s": 1.0})
    assert mode(run) == 0o700
    names = {p.name for p in assert_private(run / "checkpoint")}
    assert {"weights.safetensors", "optim.pt", "replay.npz", "state.json", "config.json"} <= names
    save_checkpoint(agent(), run / "checkpoint")  # the swap keeps it so
    assert_private(run / "checkpoint")
    learner_run = tmp_path / "learner-run"
    save_learner_checkpoint(agent(), learner_run / "checkpoint", {"weights_version": 3})
    assert mode(learner_run) == 0o700 and len(assert_private(learner_run / "checkpoint")) == 4


def test_a_release_keeps_ordinary_modes(tmp_path: Path) -> None:
    save_release(agent(), tmp_path / "results" / "rel", {"note": "published"})
    assert mode(tmp_path / "results" / "rel") == 0o755
    assert {mode(p) for p in (tmp_path / "results" / "rel").iterdir()} == {0o644}


@pytest.mark.skipif(redis_server_binary() is None, reason="redis-server is not installed")
def test_the_embedded_redis_data_is_private(tmp_path: Path) -> None:
    data = tmp_path / "redis"
    data.mkdir(mode=0o755)
    proc = start_local_redis(dir=data, password=secrets.token_hex(8), appendfsync="always")
    try:
        client = proc.client()
        client.hset("silo:ep:0:0", "header", b"an episode")  # in the AOF once acknowledged
        files = assert_private(data)
        aof = [f for f in files if f.parent.name == "appendonlydir"]
        assert any(f.name.endswith(".aof") for f in aof) and any(f.name.endswith(".manifest") for f in aof)
        assert {"redis.log", f"redis-{proc.port}.conf"} <= {f.name for f in files}
        client.bgrewriteaof()  # new AOF files after a rewrite are private too
        client.close()
        proc.restart(hard=True)
        assert proc.client().hget("silo:ep:0:0", "header") == b"an episode"
        assert_private(data)
    finally:
        proc.stop()


@pytest.mark.skipif(redis_server_binary() is None, reason="redis-server is not installed")
def test_an_older_redis_data_dir_is_made_private_on_start(tmp_path: Path) -> None:
    data = tmp_path / "redis"
    proc = start_local_redis(dir=data, password="pw-old")
    proc.client().set("k", "v")
    proc.stop()
    for path in [data, *data.rglob("*")]:  # as a server started with umask 022 left them
        os.chmod(path, 0o755 if path.is_dir() else 0o644)
    proc.start()
    try:
        assert_private(data)
        assert proc.client().get("k") == b"v"
    finally:
        proc.stop()


def test_make_private_tree(tmp_path: Path) -> None:
    (tmp_path / "a" / "b").mkdir(parents=True)
    (tmp_path / "a" / "b" / "f").write_text("x")
    (tmp_path / "a" / "g").write_text("y")
    os.symlink(tmp_path / "a" / "g", tmp_path / "a" / "link")
    make_private_tree(tmp_path / "a")
    assert (mode(tmp_path / "a"), mode(tmp_path / "a" / "b")) == (0o700, 0o700)
    assert (mode(tmp_path / "a" / "b" / "f"), mode(tmp_path / "a" / "g")) == (0o600, 0o600)
