"""The embedded distributed run (`python -m services.train`, a local Ray) keeps every server on
loopback and Ray's state files private: one real run with 2 actors and the evaluator, its
process tree (driver, Ray's GCS, raylet, agents, dashboard, workers, actors, the learner, the
redis-server) read from /proc while the actors run."""

from __future__ import annotations

import os
import stat
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from listening import Listener, listeners, process_tree
from test_distributed import (
    FAKE_ENV,
    base_env,
    cfg_flags,
    driver,
    fake_cfg,
    fake_demo_files,
    kill_group,
    kill_pid_files,
    needs_redis,
    wait_for,
)

from services.driver.ray_cluster import ray_temp_dir

NOT_LOOPBACK_ALLOWED: dict[str, str] = {}
"""Process name -> why it may listen beyond loopback in the embedded default (none may)."""

ACTORS = 2


@dataclass(frozen=True)
class RunningTree:
    """A snapshot of the run while its actors work."""

    pids: set[int]
    sockets: list[Listener]
    cmdlines: dict[int, list[str]]


def actor_processes(pids: set[int]) -> list[int]:
    """The Ray actor processes of the run (rollout workers and the evaluator)."""
    out = []
    for pid in pids:
        try:
            name = Path(f"/proc/{pid}/comm").read_text().strip()
        except OSError:
            continue
        if name.startswith("ray::") and name not in ("ray::IDLE", "ray::DashboardA", "ray::RuntimeEnv"):
            out.append(pid)
    return out


def cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


@pytest.fixture(scope="module")
def running_tree(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningTree]:
    tmp = tmp_path_factory.mktemp("loopback")
    train, test = fake_demo_files(tmp)
    cfg = fake_cfg(train, test, steps=10**6, updates_per_episode=2, batch_size=32, checkpoint_every=100)
    out = tmp / "run"
    args = [*cfg_flags(cfg), "--out", str(out), "--actors", str(ACTORS), "--metrics-port", "0"]
    args += ["--grpc-port", "0", "--env-factory", FAKE_ENV, "--no-progress"]
    log = tmp / "driver.log"
    proc = driver(args, base_env(), log)
    try:
        try:
            wait_for(
                "a checkpoint (the actors produce)", lambda: (out / "checkpoint" / "state.json").is_file(), 300, 0.5
            )
            wait_for(
                "the actors and the evaluator",
                lambda: len(actor_processes(process_tree(proc.pid))) >= ACTORS + 1,
                120,
                0.5,
            )
        except TimeoutError:
            pytest.fail(f"the run did not come up:\n{log.read_text()[-3000:]}")
        pids = process_tree(proc.pid)
        yield RunningTree(pids, listeners(pids), {pid: cmdline(pid) for pid in pids})
    finally:
        kill_group(proc)
        kill_pid_files(out / "learner.pid", out / "redis" / "redis.pid")


@needs_redis
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_every_listening_socket_of_an_embedded_run_is_on_loopback(running_tree: RunningTree) -> None:
    """Every TCP listener and bound UDP socket of every process of the run is on 127.0.0.0/8 or
    ::1, Ray's included (GCS, raylet, object manager, core workers, dashboard, agents, metrics)."""
    socks = running_tree.sockets
    names = {s.name for s in socks}
    # the run's own servers and Ray's are all in the snapshot (else the check proves nothing)
    assert {"gcs_server", "raylet", "redis-server"} <= names, names
    assert sum(s.name.startswith("ray::") for s in socks) >= ACTORS + 1, [str(s) for s in socks]
    wide = [s for s in socks if not s.loopback and s.name not in NOT_LOOPBACK_ALLOWED]
    assert not wide, "listening beyond loopback:\n" + "\n".join(map(str, wide))


@needs_redis
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_ray_temp_dir_of_an_embedded_run_is_private(running_tree: RunningTree) -> None:
    """Ray's session (sockets, logs, spilled objects) lives below a 0700 folder of the user, not in
    the world-writable /tmp/ray, and its Unix socket paths fit the 107-byte limit."""
    private = ray_temp_dir().parent
    st = os.lstat(private)
    assert stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid()
    assert stat.S_IMODE(st.st_mode) == 0o700, oct(st.st_mode)
    sessions = {
        a.split("=", 1)[1]
        for args in running_tree.cmdlines.values()
        for a in args
        if a.startswith(("--session_dir=", "--session-dir="))
    }
    assert sessions, "no Ray process names its session dir"
    for session in sessions:
        assert Path(session).resolve().is_relative_to(private), (session, private)
        sockets = Path(session) / "sockets"
        assert all(len(str(p)) <= 107 for p in sockets.iterdir()), list(sockets.iterdir())


def test_ray_temp_dir_is_made_private_and_refuses_a_foreign_one(tmp_path: Path) -> None:
    """`ray_temp_dir` creates its folder 0700 under any umask, tightens one of the user's that
    is wider, and refuses a symlink in its place."""
    old = os.umask(0o000)
    try:
        got = ray_temp_dir(tmp_path)
    finally:
        os.umask(old)
    assert got.parent.parent == tmp_path and stat.S_IMODE(os.lstat(got.parent).st_mode) == 0o700
    os.chmod(got.parent, 0o777)
    assert ray_temp_dir(tmp_path) == got and stat.S_IMODE(os.lstat(got.parent).st_mode) == 0o700
    other = tmp_path / "elsewhere"
    other.mkdir()
    os.rmdir(got.parent)
    os.symlink(other, got.parent)
    with pytest.raises(RuntimeError, match="is a symlink or not a folder"):
        ray_temp_dir(tmp_path)
