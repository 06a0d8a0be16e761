"""Redis replay against a real redis-server (fixture `redis_server` / `redis_proc` in conftest.py)."""

from __future__ import annotations

import dataclasses
import logging
import socket
import threading
from pathlib import Path

import numpy as np
import pytest
import redis
from redis.backoff import NoBackoff
from redis.retry import Retry

from silo.distributed.redis_server import RedisProcess, start_local_redis
from silo.distributed.replay_redis import (
    RedisReplayMirror,
    RedisReplayWriter,
    ReplayKeys,
    connect,
    stored_seqs,
)
from silo.replay import EpisodeReplay, LowEpisode, MetaReplay, MetaTransition
from silo.wire import EpisodeRecord, encode_episode

OBS, GOAL, ACT, T, W = 21, 3, 2, 12, 5


def make_record(actor: int, seq: int, length: int = T, num_meta: int = 3, terminated: bool = False) -> EpisodeRecord:
    rng = np.random.default_rng(1000 * actor + seq)
    obs = rng.normal(size=(length + 1, OBS)).astype(np.float32)
    ag = (obs[:, :GOAL] * 0.05).astype(np.float32)
    low = LowEpisode(
        obs=obs,
        achieved=ag,
        goals=(ag[1:] + 0.01).astype(np.float32),
        actions=rng.uniform(-1, 1, (length, ACT)).astype(np.float32),
        terminated=terminated,
    )
    meta = []
    for i in range(num_meta):
        c = (0.05 * rng.normal(size=(W, GOAL))).astype(np.float32)  # demo frames: positions (m)
        m = (np.arange(W) < W - i % 2).astype(np.float32)
        meta.append(MetaTransition(obs[i], c, m, int(rng.integers(W)), -1.0 * i, obs[i + 1], c, m, i == num_meta - 1))
    return EpisodeRecord(actor, seq, low, meta, env_steps=length, policy_version=seq // 3)


def replays(capacity: int = 1000, obs: int = OBS) -> tuple[EpisodeReplay, MetaReplay]:
    return EpisodeReplay(capacity, T, obs, GOAL, ACT, 0.05), MetaReplay(capacity * 5, W, obs, GOAL)


def mirror_for(url: str, **kw: object) -> tuple[RedisReplayMirror, EpisodeReplay, MetaReplay, list[EpisodeRecord]]:
    low, meta = replays()
    seen: list[EpisodeRecord] = []
    m = RedisReplayMirror(url, low_replay=low, meta_replay=meta, on_episode=seen.append, **kw)  # type: ignore[arg-type]
    return m, low, meta, seen


def same_state(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def episode_keys(r: redis.Redis, prefix: str = "silo") -> set[bytes]:
    return set(r.scan_iter(match=f"{prefix}:ep:*", count=1000))


def test_roundtrip_equals_arrays(redis_server: str) -> None:
    w = RedisReplayWriter(redis_server, capacity_episodes=100)
    recs = [
        make_record(0, 0),
        make_record(0, 1, length=7, num_meta=0, terminated=True),
        make_record(1, 0, length=1, num_meta=1),
        make_record(2, 5, num_meta=5),
    ]
    ns = [w.insert(r) for r in recs]
    assert ns == [1, 2, 3, 4]
    mirror, low, meta, seen = mirror_for(redis_server)
    assert mirror.sync() == 4
    ref_low, ref_meta = replays()
    for r in recs:
        ref_low.add(r.low)
        for tr in r.meta:
            ref_meta.add(tr)
    assert same_state(low.state(), ref_low.state())
    assert same_state(meta.state(), ref_meta.state())
    assert [(r.actor_id, r.seq, r.policy_version, r.env_steps) for r in seen] == [
        (r.actor_id, r.seq, r.policy_version, r.env_steps) for r in recs
    ]
    for got, want in zip(seen, recs, strict=True):
        assert np.array_equal(got.low.obs, want.low.obs) and got.low.terminated == want.low.terminated
    stats = w.server_stats()
    assert stats["episodes"] == 4 and stats["stored"] == 4
    assert stats["env_steps"] == sum(r.env_steps for r in recs) == w.env_steps == mirror.env_steps
    assert stats["bytes"] == w.bytes == mirror.bytes > 0
    assert mirror.sync() == 0 and mirror.lag() == 0


def test_exactly_once_with_retries(redis_server: str) -> None:
    w1 = RedisReplayWriter(redis_server, capacity_episodes=1000)
    w2 = RedisReplayWriter(redis_server, capacity_episodes=1000)  # e.g. a retry from a new connection
    mirror, low, _, seen = mirror_for(redis_server, batch_size=7)
    rng = np.random.default_rng(0)
    inserted: list[tuple[int, int]] = []
    for seq in range(15):
        for actor in (3, 0, 7):
            rec = make_record(actor, seq)
            assert w1.insert(rec) > 0
            inserted.append((actor, seq))
            for _ in range(int(rng.integers(0, 3))):  # retries of this one and of an older one
                assert w2.insert(rec) == 0
                old = inserted[int(rng.integers(len(inserted)))]
                assert w1.insert(make_record(*old)) == 0
        if seq % 4 == 0:
            mirror.sync()
    mirror.sync()
    want = {a: list(range(15)) for a in (0, 3, 7)}
    assert stored_seqs(w1.client) == want
    assert sorted((r.actor_id, r.seq) for r in seen) == sorted(inserted)
    assert len(set((r.actor_id, r.seq) for r in seen)) == len(seen) == len(low) == 45
    assert w1.server_stats()["duplicates"] == w1.duplicates + w2.duplicates > 0
    assert w1.next_seq(7) == 15 and w1.next_seq(99) == 0


def _resp(*args: bytes | str | int) -> bytes:
    out = [f"*{len(args)}\r\n".encode()]
    for a in args:
        b = a if isinstance(a, bytes) else str(a).encode()
        out += [f"${len(b)}\r\n".encode(), b, b"\r\n"]
    return b"".join(out)


def _read_until(s: socket.socket, token: bytes, count: int, timeout_s: float = 5.0) -> bytes:
    s.settimeout(timeout_s)
    buf = b""
    while buf.count(token) < count:
        chunk = s.recv(1 << 16)
        if not chunk:
            break
        buf += chunk
    return buf


def test_interrupted_insert_leaves_no_half_episode(redis_proc: RedisProcess, redis_server: str) -> None:
    w = RedisReplayWriter(redis_server, capacity_episodes=10)
    keys = ReplayKeys()
    rec = make_record(4, 0)
    fields = encode_episode(rec)
    assert redis_proc.password is not None
    # 1. A MULTI/EXEC transaction whose client dies before EXEC: nothing is applied.
    with socket.create_connection(("127.0.0.1", redis_proc.port)) as s:
        s.sendall(_resp("AUTH", redis_proc.password) + _resp("MULTI"))
        s.sendall(_resp("HSET", keys.episode(4, 0), *[x for kv in fields.items() for x in kv]))
        s.sendall(_resp("XADD", keys.stream, "*", "key", keys.episode(4, 0), "actor", 4, "seq", 0, "n", 1))
        assert _read_until(s, b"QUEUED", 2).count(b"QUEUED") == 2  # both commands queued, then the client dies
    # 2. The insert script's EVALSHA cut off mid-command (the client crashed while sending): nothing.
    sha = w._script.sha
    w.client.script_load(w._script.script)
    args: list[bytes | str | int] = [w.capacity, 4, 0, rec.env_steps, 1]
    for k, v in fields.items():
        args += [k, v]
    cmd = _resp("EVALSHA", sha, 5, keys.stream, keys.episode(4, 0), keys.stats, keys.trimmed_seq, keys.actor_seq, *args)
    with socket.create_connection(("127.0.0.1", redis_proc.port)) as s:
        s.sendall(_resp("AUTH", redis_proc.password) + cmd[: len(cmd) - 100])
        assert _read_until(s, b"+OK", 1) == b"+OK\r\n"  # AUTH answered; the EVALSHA waits for its rest
    r = w.client
    assert r.ping() and r.xlen(keys.stream) == 0 and episode_keys(r) == set() and not r.exists(keys.stats)
    # The same episode then goes in whole, once.
    assert w.insert(rec) == 1 and w.insert(rec) == 0
    assert stored_seqs(r) == {4: [0]} and episode_keys(r) == {keys.episode(4, 0).encode()}


def test_trim_keeps_capacity_and_mirror_consistent(redis_server: str) -> None:
    cap = 10
    w = RedisReplayWriter(redis_server, capacity_episodes=cap)
    follower, _, _, f_seen = mirror_for(redis_server)
    lagging, _, _, l_seen = mirror_for(redis_server)
    for seq in range(13):
        for actor in (0, 1):
            w.insert(make_record(actor, seq))
        follower.sync()
    r = w.client
    assert r.xlen(ReplayKeys().stream) == cap
    in_stream = stored_seqs(r)
    assert in_stream == {0: list(range(8, 13)), 1: list(range(8, 13))}
    assert episode_keys(r) == {ReplayKeys().episode(a, s).encode() for a in (0, 1) for s in range(8, 13)}
    stats = w.server_stats()
    assert stats["episodes"] == 26 and stats["trimmed"] == 16 and stats["stored"] == cap
    # A mirror that kept up saw everything; one that lagged sees what is left and counts the gap.
    assert len(f_seen) == 26 and follower.missed == follower.missing == follower.corrupt == 0
    assert lagging.sync() == cap and lagging.missed == 0  # first read: starts at the oldest entry
    assert sorted((x.actor_id, x.seq) for x in l_seen) == [(a, s) for a in (0, 1) for s in range(8, 13)]
    for seq in range(13, 20):  # now lag by more than the capacity: 14 inserts, 10 kept
        for actor in (0, 1):
            w.insert(make_record(actor, seq))
    assert lagging.sync() == cap and lagging.missed == 4 and lagging.missing == 0
    # A very late retry of a trimmed episode is refused as stale and does not come back.
    assert w.insert(make_record(0, 3)) == 0 and w.server_stats()["stale"] == 1
    assert 3 not in stored_seqs(r)[0] and len(episode_keys(r)) == cap


def test_rebuild_and_resume_give_same_contents(redis_server: str) -> None:
    w = RedisReplayWriter(redis_server, capacity_episodes=50)
    a, a_low, a_meta, _ = mirror_for(redis_server, batch_size=4)
    for seq in range(12):
        w.insert(make_record(seq % 3, seq, length=3 + seq % 5, num_meta=seq % 4))
        if seq == 5:
            a.sync()
            checkpoint = a.state()
    a.sync()
    b, b_low, b_meta, b_seen = mirror_for(redis_server, batch_size=5)
    assert b.rebuild() == 12 and len(b_seen) == 12
    assert same_state(a_low.state(), b_low.state()) and same_state(a_meta.state(), b_meta.state())
    with pytest.raises(ValueError, match="empty"):
        b.rebuild()
    # A learner restored from a checkpoint (replays + mirror position) continues where it was.
    c, c_low, c_meta, c_seen = mirror_for(redis_server)
    for seq in range(6):
        rec = make_record(seq % 3, seq, length=3 + seq % 5, num_meta=seq % 4)
        c_low.add(rec.low)
        for tr in rec.meta:
            c_meta.add(tr)
    c.load_state(checkpoint)
    assert c.sync() == 6 and [x.seq for x in c_seen] == list(range(6, 12))
    assert same_state(a_low.state(), c_low.state()) and same_state(a_meta.state(), c_meta.state())


def test_clean_restart_keeps_episodes_everysec(tmp_path: Path) -> None:
    """SIGTERM flushes and fsyncs the AOF, so even appendfsync everysec loses nothing acknowledged."""
    proc = start_local_redis(dir=tmp_path / "r", password="pw-everysec", appendfsync="everysec")
    try:
        w = RedisReplayWriter(proc.url, password="pw-everysec", capacity_episodes=100)
        for seq in range(20):
            assert w.insert(make_record(seq % 2, seq)) > 0
        proc.restart()  # SIGTERM, then start with the same dir
        assert {k: len(v) for k, v in w.stored_seqs().items()} == {0: 10, 1: 10}
        assert w.insert(make_record(0, 20)) == 21  # script cache is gone: reloaded transparently
        m = RedisReplayMirror(proc.url, password="pw-everysec", low_replay=replays()[0])
        assert m.rebuild() == 21 and m.corrupt == 0
    finally:
        proc.stop()


def test_kill9_with_fsync_always_keeps_every_acknowledged_episode(redis_proc: RedisProcess, redis_server: str) -> None:
    w = RedisReplayWriter(redis_server, capacity_episodes=1000)
    acked: list[tuple[int, int]] = []
    errors: list[BaseException] = []
    stop = threading.Event()
    enough = threading.Event()

    def actor() -> None:
        seq = 0
        try:
            while not stop.is_set() and seq < 400:
                w.insert(make_record(1, seq))  # rides through the restart by retrying (idempotent)
                acked.append((1, seq))
                seq += 1
                if seq == 60:
                    enough.set()
        except BaseException as exc:
            errors.append(exc)
            enough.set()

    t = threading.Thread(target=actor)
    t.start()
    assert enough.wait(30)
    redis_proc.kill()  # SIGKILL mid-stream of inserts
    n_before = len(acked)
    redis_proc.start()
    while len(acked) < n_before + 20 and t.is_alive() and not errors:
        threading.Event().wait(0.01)
    stop.set()
    t.join(30)
    assert not errors, errors
    seqs = w.stored_seqs()
    assert seqs == {1: [s for _, s in acked]}  # every acknowledged episode, once, in order
    m, low, _, _ = mirror_for(redis_server)
    assert m.rebuild() == len(acked) and m.corrupt == m.missing == 0 and len(low) == len(acked)


def test_corrupt_entries_are_skipped_and_counted(redis_server: str, caplog: pytest.LogCaptureFixture) -> None:
    w = RedisReplayWriter(redis_server, capacity_episodes=100)
    for seq in range(5):
        w.insert(make_record(0, seq))
    r, keys = w.client, ReplayKeys()
    r.hset(keys.episode(0, 1), "header", b"{not json")
    r.hset(keys.episode(0, 2), "low.obs", b"\x00" * 10)  # wrong size for its declared shape
    r.hset(keys.episode(0, 3), "header", encode_episode(make_record(5, 9))["header"])  # not what the stream says
    mirror, low, _, seen = mirror_for(redis_server)
    with caplog.at_level(logging.WARNING, logger="silo.distributed.replay_redis"):
        assert mirror.sync() == 2
    assert mirror.corrupt == 3 and [x.seq for x in seen] == [0, 4] and len(low) == 2
    assert sum("corrupt" in rec.message for rec in caplog.records) == 3
    # An episode that decodes but does not fit the learner's replay shapes is rejected, not added.
    small = EpisodeReplay(10, T, OBS - 1, GOAL, ACT, 0.05)
    other = RedisReplayMirror(redis_server, low_replay=small)
    assert other.sync() == 0 and other.rejected == 2 and other.corrupt == 3 and len(small) == 0


def _garbled(rec: EpisodeRecord, where: str) -> EpisodeRecord:
    """`rec` with one finite but impossible value (what a broken or hostile writer could store)."""
    low, meta = rec.low, list(rec.meta)
    if where == "next_cands":  # a candidate frame 1e30 m away
        cands = meta[0].next_cands.copy()
        cands[0, 0] = 1e30
        meta[0] = dataclasses.replace(meta[0], next_cands=cands)
    elif where == "action":  # outside the action space [-1, 1]
        actions = low.actions.copy()
        actions[3, 1] = 40.0
        low = dataclasses.replace(low, actions=actions)
    elif where == "achieved":  # the block 5 m from the table
        achieved = low.achieved.copy()
        achieved[2, 0] = 5.0
        low = dataclasses.replace(low, achieved=achieved)
    elif where == "obs":
        obs = low.obs.copy()
        obs[1, 7] = -3e8
        low = dataclasses.replace(low, obs=obs)
    return dataclasses.replace(rec, low=low, meta=meta)


def test_out_of_bounds_entries_are_skipped_and_counted_as_corrupt(
    redis_server: str, caplog: pytest.LogCaptureFixture
) -> None:
    """Finite garbage decodes, but the mirror checks the schema's bounds and counts it as corrupt."""
    w = RedisReplayWriter(redis_server, capacity_episodes=100)
    w.insert(make_record(0, 0))
    for seq, where in enumerate(("next_cands", "action", "achieved", "obs"), start=1):
        w.insert(_garbled(make_record(0, seq), where))
    w.insert(make_record(0, 5))
    mirror, low, meta, seen = mirror_for(redis_server)
    with caplog.at_level(logging.WARNING, logger="silo.distributed.replay_redis"):
        assert mirror.sync() == 2
    assert [x.seq for x in seen] == [0, 5] and len(low) == 2 and len(meta) == 6
    assert mirror.corrupt == 4 and mirror.rejected == 0 and mirror.counters()["corrupt"] == 4
    messages = [rec.message for rec in caplog.records if "corrupt" in rec.message]
    assert len(messages) == 4 and all("out of bounds" in m for m in messages)
    assert np.abs(meta.state()["data.next_cands"]).max() < 10.0  # nothing of the garbage got in


def test_wrong_password_is_refused(redis_proc: RedisProcess, redis_server: str) -> None:
    with pytest.raises(redis.AuthenticationError):
        RedisReplayWriter(redis_proc.url, password="wrong", capacity_episodes=10).insert(make_record(0, 0))
    with pytest.raises(redis.AuthenticationError):
        redis.Redis(port=redis_proc.port, retry=Retry(NoBackoff(), 0)).ping()  # no password at all
    assert connect(redis_server).ping()  # the right one, from $SILO_REDIS_PASSWORD


def test_out_of_memory_refuses_whole_insert(redis_server: str) -> None:
    w = RedisReplayWriter(redis_server, capacity_episodes=10)
    assert w.insert(make_record(0, 0)) == 1
    r = w.client
    r.config_set("maxmemory", 1)  # far below what is in use: every write is refused
    try:
        with pytest.raises(redis.exceptions.OutOfMemoryError):
            w.insert(make_record(0, 1))
    finally:
        r.config_set("maxmemory", 0)
    assert stored_seqs(r) == {0: [0]} and len(episode_keys(r)) == 1 and w.server_stats()["episodes"] == 1
    assert w.insert(make_record(0, 1)) == 2


def test_restart_counts_are_exported_as_silo_restarts_total(redis_proc: RedisProcess, redis_server: str) -> None:
    """`p:ctl:restarts` (counted by the driver, the learner and the restarted actors) is the
    counter `silo_restarts_total{process=...}` of the replay exporter, every kind present."""
    from prometheus_client import generate_latest

    from silo.distributed.control import ControlPlane
    from silo.distributed.replay_metrics import replay_registry

    ctl = ControlPlane(connect(redis_server), "silo")
    ctl.count_restart("redis")
    ctl.count_restart("redis")
    assert ctl.count_restart("meta_worker", 3) == 3
    text = generate_latest(replay_registry(redis_server, redis_proc.password, "silo")).decode()
    assert 'silo_restarts_total{process="redis"} 2.0' in text
    assert 'silo_restarts_total{process="meta_worker"} 3.0' in text
    assert 'silo_restarts_total{process="learner"} 0.0' in text
    assert ctl.restarts() == {"redis": 2, "meta_worker": 3}
    ctl.reset()
    assert ctl.restarts() == {}
    ctl.r.close()
