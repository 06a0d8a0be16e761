"""Redis-backed episode replay: actors insert whole episodes, the learner mirrors them into memory.

Key layout (prefix `p`, default "silo"; see docs/replay.md for the full design):

- `p:ep:<actor>:<seq>`  hash: one encoded episode (`silo.wire.encode_episode` fields);
- `p:episodes`          stream: one entry per stored episode, oldest first, fields
                        `key` (the hash's key), `actor`, `seq`, `env_steps`, `n` (global insert number);
- `p:stats`             hash: server-side totals `episodes`, `env_steps`, `bytes`, `trimmed`,
                        `duplicates`, `stale`;
- `p:actor_seq`         hash actor -> highest seq stored (for `next_seq` after an actor restart);
- `p:trimmed_seq`       hash actor -> highest seq trimmed away (for dedup of very late retries).

`RedisReplayWriter.insert` runs one Lua script: Redis runs a script as one atomic, isolated
unit and writes its effects to the AOF as one MULTI/EXEC block, so an episode is stored whole
(hash + stream entry + counters + trimming) or not at all, and the stream never names a hash
that the same script trimmed away. The script is idempotent per (actor_id, seq), so clients may
retry it freely after a lost reply (redis-py does so on connection errors).

`RedisReplayMirror.sync` follows the stream with XREAD from its last id, fetches the hashes in
one pipeline, decodes, validates and adds them to the learner's in-memory `EpisodeReplay` /
`MetaReplay`, then calls `on_episode(record)`. Corrupt entries (undecodable, NaN/Inf, or with
values outside the schema's bounds, `silo.distributed.replay_bounds`) are counted and skipped.
"""

from __future__ import annotations

import logging
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit, urlunsplit

import numpy as np
import redis
from redis.backoff import ExponentialBackoff
from redis.retry import Retry

from silo.distributed.replay_bounds import EpisodeBounds, bounds_for, episode_problem
from silo.replay import EpisodeReplay, MetaReplay
from silo.wire import EpisodeRecord, WireError, decode_episode, encode_episode

log = logging.getLogger(__name__)

PASSWORD_ENV = "SILO_REDIS_PASSWORD"
DEFAULT_URL = "redis://127.0.0.1:6379/0"

# KEYS: 1 stream, 2 episode hash, 3 stats hash, 4 trimmed_seq hash, 5 actor_seq hash
# ARGV: 1 capacity, 2 actor, 3 seq, 4 env_steps, 5 bytes, 6.. field, value, field, value, ...
# Returns {n, stream id} for a new episode, {0, "duplicate"|"stale"} otherwise.
# The `#!lua` shebang (Redis >= 7) makes Redis refuse the whole script up front when it is out
# of memory, instead of failing at a later write after the first one has been applied.
# Every check comes before the first write, and no write below can fail on valid arguments.
_INSERT_LUA = """#!lua
local actor, seq = ARGV[2], tonumber(ARGV[3])
if redis.call('EXISTS', KEYS[2]) == 1 then
  redis.call('HINCRBY', KEYS[3], 'duplicates', 1)
  return {0, 'duplicate'}
end
local trimmed = redis.call('HGET', KEYS[4], actor)
if trimmed and seq <= tonumber(trimmed) then
  redis.call('HINCRBY', KEYS[3], 'stale', 1)
  return {0, 'stale'}
end
redis.call('HSET', KEYS[2], unpack(ARGV, 6))
local n = redis.call('HINCRBY', KEYS[3], 'episodes', 1)
redis.call('HINCRBY', KEYS[3], 'env_steps', ARGV[4])
redis.call('HINCRBY', KEYS[3], 'bytes', ARGV[5])
local prev = redis.call('HGET', KEYS[5], actor)
if (not prev) or seq > tonumber(prev) then
  redis.call('HSET', KEYS[5], actor, ARGV[3])
end
local id = redis.call('XADD', KEYS[1], '*', 'key', KEYS[2], 'actor', actor, 'seq', ARGV[3],
                      'env_steps', ARGV[4], 'n', n)
local cap = tonumber(ARGV[1])
local len = redis.call('XLEN', KEYS[1])
if len > cap then
  local old = redis.call('XRANGE', KEYS[1], '-', '+', 'COUNT', len - cap)
  for _, e in ipairs(old) do
    local f, k, a, s = e[2], nil, nil, nil
    for i = 1, #f, 2 do
      if f[i] == 'key' then k = f[i + 1] elseif f[i] == 'actor' then a = f[i + 1]
      elseif f[i] == 'seq' then s = f[i + 1] end
    end
    if k then redis.call('DEL', k) end
    if a and s then
      local t = redis.call('HGET', KEYS[4], a)
      if (not t) or tonumber(s) > tonumber(t) then redis.call('HSET', KEYS[4], a, s) end
    end
  end
  redis.call('XTRIM', KEYS[1], 'MAXLEN', cap)
  redis.call('HINCRBY', KEYS[3], 'trimmed', #old)
end
return {n, id}
"""


@dataclass(frozen=True)
class ReplayKeys:
    """The Redis key names under one prefix (see the module docstring)."""

    prefix: str = "silo"

    @property
    def stream(self) -> str:
        return f"{self.prefix}:episodes"

    @property
    def stats(self) -> str:
        return f"{self.prefix}:stats"

    @property
    def actor_seq(self) -> str:
        return f"{self.prefix}:actor_seq"

    @property
    def trimmed_seq(self) -> str:
        return f"{self.prefix}:trimmed_seq"

    def episode(self, actor_id: int, seq: int) -> str:
        return f"{self.prefix}:ep:{actor_id}:{seq}"


def redact_url(url: str) -> str:
    """`url` without its password, for logs."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    host = parts.hostname or ""
    netloc = f"{parts.username or ''}:***@{host}" + (f":{parts.port}" if parts.port else "")
    return urlunsplit(parts._replace(netloc=netloc))


def _not_auth_error(error: Exception) -> bool:
    return not isinstance(error, redis.AuthenticationError)


def _retry(retries: int, stop: threading.Event | None = None) -> Retry:
    """Exponential backoff retries on connection errors, but none on a refused password
    (redis-py's `AuthenticationError` is a `ConnectionError`, which would retry it ~10 s), and
    none once `stop` is set (checked at every failure, so it also ends a retry loop under way)."""
    is_retryable = _not_auth_error
    if stop is not None:
        # a plain closure: redis-py deep-copies the Retry into every connection, and deepcopy
        # keeps functions (and so this Event) shared, where it would copy a bound method's object
        def is_retryable(error: Exception) -> bool:
            return not stop.is_set() and _not_auth_error(error)

    try:
        return Retry(ExponentialBackoff(cap=2.0, base=0.05), retries, is_retryable=is_retryable)
    except TypeError:  # redis-py < 8 has no is_retryable
        return Retry(ExponentialBackoff(cap=2.0, base=0.05), retries)


def connect(
    url: str = DEFAULT_URL,
    password: str | None = None,
    *,
    socket_timeout_s: float = 30.0,
    retries: int = 8,
    stop: threading.Event | None = None,
) -> redis.Redis:
    """A redis-py client (bytes replies) for `url`.

    Password: `password`, else $SILO_REDIS_PASSWORD, else none; a password inside `url`
    (`redis://:pw@host:port/db`) takes precedence over both (redis-py's rule). Commands are
    retried up to `retries` times with exponential backoff (50 ms doubling, capped at 2 s,
    about 10 s in all) on connection errors, timeouts and "loading the dataset" replies, which
    is enough to ride through a Redis restart, but not on a refused password. Retrying is safe
    for the replay's commands: the insert script is idempotent and the mirror only reads.

    `stop`: once this event is set (a shutdown), a failing command is not retried any more, and
    a retry loop under way ends at its next failure: a process that is stopping must not spend
    ~10 s per command on a Redis that is already gone.
    """
    if password is None:
        password = os.environ.get(PASSWORD_ENV) or None
    return redis.Redis.from_url(
        url,
        password=password,
        socket_timeout=socket_timeout_s,
        socket_connect_timeout=min(socket_timeout_s, 5.0),
        retry=_retry(retries, stop),
        retry_on_error=[redis.ConnectionError, redis.TimeoutError],
        decode_responses=False,
        protocol=2,
    )


def _int(v: bytes | str | None, default: int = 0) -> int:
    return default if v is None else int(v)


def stored_seqs(client: redis.Redis, key_prefix: str = "silo", chunk: int = 1000) -> dict[int, list[int]]:
    """actor id -> the seqs the stream holds for it, in stream order, repeats kept.

    This is what a mirror rebuilt now would read (before decoding); an actor's list has a
    repeat only if an episode was stored twice, which the insert script rules out.
    """
    keys = ReplayKeys(key_prefix)
    out: dict[int, list[int]] = {}
    start = "-"
    while True:
        reply: Any = client.xrange(keys.stream, min=start, max="+", count=chunk)
        entries: list[tuple[bytes, dict[bytes, bytes]]] = reply
        for _, fields in entries:
            out.setdefault(int(fields[b"actor"]), []).append(int(fields[b"seq"]))
        if len(entries) < chunk:
            return out
        start = "(" + entries[-1][0].decode()


def _stream_entries(reply: Any) -> list[tuple[bytes, dict[bytes, bytes]]]:
    """The (id, fields) entries of a one-stream XREAD reply, RESP2 (list) or RESP3 (dict)."""
    if not reply:
        return []
    if isinstance(reply, dict):
        entries = next(iter(reply.values()))[0]  # RESP3: {stream: [[entries]]}
    else:
        entries = reply[0][1]
    return [(sid, fields) for sid, fields in entries]


class RedisReplayWriter:
    """Stores episodes in Redis, at most `capacity_episodes`.

    Contract of `insert`: when it returns, the episode is stored whole and acknowledged by
    Redis (durable against a Redis crash only with `appendfsync always`, see docs/replay.md),
    or it raises and the episode is either stored whole or not at all: retrying the same
    (actor_id, seq) is always safe. (actor_id, seq) must identify one episode forever under a
    key prefix: a restarted actor continues from `next_seq(actor_id)`.

    All writers of one prefix must use the same `capacity_episodes` (each insert trims the
    stream to the capacity its writer was given).
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        password: str | None = None,
        key_prefix: str = "silo",
        capacity_episodes: int = 100_000,
        *,
        client: redis.Redis | None = None,
        socket_timeout_s: float = 30.0,
        retries: int = 8,
    ) -> None:
        if capacity_episodes < 1:
            raise ValueError(f"capacity_episodes must be >= 1, not {capacity_episodes}")
        self.url = redact_url(url)
        self.keys = ReplayKeys(key_prefix)
        self.capacity = int(capacity_episodes)
        self._r = (
            client if client is not None else connect(url, password, socket_timeout_s=socket_timeout_s, retries=retries)
        )
        self._script = self._r.register_script(_INSERT_LUA)
        self.inserted = 0
        """Episodes this writer stored (duplicates not counted)."""
        self.duplicates = 0
        """Inserts refused as already stored ("duplicate") or older than the trimmed window ("stale")."""
        self.env_steps = 0
        """Env steps (transitions) of the episodes this writer stored."""
        self.bytes = 0
        """Encoded bytes (field values) of the episodes this writer stored."""

    @property
    def client(self) -> redis.Redis:
        return self._r

    def insert(self, record: EpisodeRecord) -> int:
        """Store `record` atomically; returns its global insert number n >= 1, or 0 if (actor_id, seq)
        was already stored (a retry) or is older than everything trimmed for that actor.

        n counts every episode ever stored under this prefix (1, 2, 3, ...; the stream entry's
        `n`). Raises `redis.RedisError` when Redis is unreachable after the client's retries,
        refuses the write (e.g. out of memory), or rejects authentication.
        """
        if record.actor_id < 0 or record.seq < 0:
            raise ValueError(f"actor_id and seq must be >= 0, got ({record.actor_id}, {record.seq})")
        fields = encode_episode(record)
        nbytes = sum(len(v) for v in fields.values())
        args: list[Any] = [self.capacity, record.actor_id, record.seq, record.env_steps, nbytes]
        for k, v in fields.items():
            args += [k, v]
        keys = [
            self.keys.stream,
            self.keys.episode(record.actor_id, record.seq),
            self.keys.stats,
            self.keys.trimmed_seq,
            self.keys.actor_seq,
        ]
        n, _ = self._script(keys=keys, args=args)
        n = int(n)
        if n == 0:
            self.duplicates += 1
        else:
            self.inserted += 1
            self.env_steps += record.env_steps
            self.bytes += nbytes
        return n

    def next_seq(self, actor_id: int) -> int:
        """The first seq that actor `actor_id` has not stored yet: highest stored seq + 1 (0 if none)."""
        v = self._r.hget(self.keys.actor_seq, str(actor_id))
        return 0 if v is None else int(v) + 1

    def stored_seqs(self) -> dict[int, list[int]]:
        """actor id -> seqs present in the stream (see the module function `stored_seqs`)."""
        return stored_seqs(self._r, self.keys.prefix)

    def server_stats(self) -> dict[str, int]:
        """Totals kept by Redis for this prefix, over all writers: episodes, env_steps, bytes,
        trimmed, duplicates, stale; plus `stored` (current stream length)."""
        raw = self._r.hgetall(self.keys.stats)
        out = {
            k: _int(raw.get(k.encode())) for k in ("episodes", "env_steps", "bytes", "trimmed", "duplicates", "stale")
        }
        out["stored"] = int(self._r.xlen(self.keys.stream))
        return out

    def counters(self) -> dict[str, int]:
        """This writer's client-side counters (for metrics)."""
        return {
            "inserted": self.inserted,
            "duplicates": self.duplicates,
            "env_steps": self.env_steps,
            "bytes": self.bytes,
        }

    def close(self) -> None:
        self._r.close()


@dataclass(frozen=True)
class _Dims:
    max_len: int
    obs: int
    goal: int
    act: int


def _replay_dims(low: EpisodeReplay) -> _Dims:
    st = low.state()  # views of the stored rows: cheap
    return _Dims(low.max_len, st["data.obs"].shape[-1], st["data.achieved"].shape[-1], st["data.actions"].shape[-1])


def _meta_dims(meta: MetaReplay) -> tuple[int, int, int]:
    st = meta.state()
    window, goal = st["data.cands"].shape[1:]
    return int(st["data.obs"].shape[-1]), int(window), int(goal)


class RedisReplayMirror:
    """The learner's in-memory copy of the Redis replay, fed from the episode stream.

    `sync` adds each new episode's low-level part to `low_replay` and its meta transitions to
    `meta_replay` (either may be None, to leave storing to `on_episode`), then calls
    `on_episode(record)` for normalisers and counters. Episodes are added in stream order,
    each exactly once per mirror object. `last_id` (a stream id) is the position: `state()` /
    `load_state()` carry it across a learner checkpoint; `rebuild()` starts over from the
    oldest stored episode (for a learner restarted with empty replays).

    Counters: `synced` episodes added, `env_steps`, `bytes` of encoded fields read; `corrupt`
    entries that failed to decode (`WireError`: bad bytes, NaN/Inf), do not match their stream
    entry, or hold values outside `bounds` (positions outside the workspace, actions outside the
    action space, floats beyond `EpisodeBounds.value_abs_max`; default `bounds_for(None)`, the
    bounds every task meets);
    `rejected` episodes that decode but do not fit the replays' shapes; `missing` entries whose
    hash was trimmed between XREAD and the fetch; `missed` episodes trimmed from the stream
    before this mirror read them (gaps in `n`). The last two are non-zero only when the mirror
    lags more than the capacity behind the writers.
    """

    def __init__(
        self,
        url: str = DEFAULT_URL,
        password: str | None = None,
        key_prefix: str = "silo",
        low_replay: EpisodeReplay | None = None,
        meta_replay: MetaReplay | None = None,
        on_episode: Callable[[EpisodeRecord], None] | None = None,
        *,
        batch_size: int = 256,
        client: redis.Redis | None = None,
        socket_timeout_s: float = 30.0,
        retries: int = 8,
        bounds: EpisodeBounds | None = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, not {batch_size}")
        self.url = redact_url(url)
        self.keys = ReplayKeys(key_prefix)
        self.low_replay, self.meta_replay, self.on_episode = low_replay, meta_replay, on_episode
        self.batch_size = batch_size
        self.bounds = bounds if bounds is not None else bounds_for(None)
        self._r = (
            client if client is not None else connect(url, password, socket_timeout_s=socket_timeout_s, retries=retries)
        )
        self._low_dims = _replay_dims(low_replay) if low_replay is not None else None
        self._meta_dims = _meta_dims(meta_replay) if meta_replay is not None else None
        self.last_id = "0-0"
        """Stream id of the last entry consumed ("0-0": none yet)."""
        self.last_n = 0
        """Global insert number `n` of the last entry consumed (0: none yet)."""
        self.synced = self.env_steps = self.bytes = 0
        self.corrupt = self.rejected = self.missing = self.missed = 0

    @property
    def client(self) -> redis.Redis:
        return self._r

    def counters(self) -> dict[str, int]:
        return {
            "synced": self.synced,
            "env_steps": self.env_steps,
            "bytes": self.bytes,
            "corrupt": self.corrupt,
            "rejected": self.rejected,
            "missing": self.missing,
            "missed": self.missed,
        }

    def state(self) -> dict[str, Any]:
        """JSON-able position and counters, for the learner's checkpoint (`state.json`)."""
        return {"last_id": self.last_id, "last_n": self.last_n, **self.counters()}

    def load_state(self, state: dict[str, Any]) -> None:
        """Resume after `state()`: the next `sync` reads only entries newer than `last_id`."""
        self.last_id, self.last_n = str(state["last_id"]), int(state["last_n"])
        for k in self.counters():
            setattr(self, k, int(state.get(k, 0)))

    def lag(self) -> int:
        """Episodes stored in Redis that this mirror has not consumed (or missed) yet."""
        return max(0, _int(self._r.hget(self.keys.stats, "episodes")) - self.last_n)

    def rebuild(self, block_ms: int = 0) -> int:
        """Read the whole stream from its oldest entry into the (empty) replays; returns episodes added.

        For a learner (re)started with fresh replays: afterwards the replays hold exactly the
        episodes Redis holds, in the same order. Raises ValueError if a replay is not empty
        (a learner restored from a checkpoint should `load_state` and `sync` instead).
        """
        for name, rep in (("low_replay", self.low_replay), ("meta_replay", self.meta_replay)):
            if rep is not None and len(rep) > 0:
                raise ValueError(f"rebuild() needs an empty {name}; it holds {len(rep)} rows")
        self.last_id, self.last_n = "0-0", 0
        return self.sync(block_ms=block_ms)

    def sync(self, block_ms: int = 0, max_episodes: int | None = None) -> int:
        """Consume every stream entry newer than `last_id` (at most `max_episodes`); returns episodes added.

        `block_ms` > 0 waits up to that many milliseconds for a first new entry when there is
        none; 0 returns at once. Entries are read `batch_size` at a time (XREAD COUNT) and
        their hashes fetched in one pipelined round trip per batch. Never raises for bad data
        (see the counters); raises `redis.RedisError` if Redis is unreachable, in which case
        everything consumed before the error stays consumed.
        """
        added = 0
        budget = max_episodes if max_episodes is not None else -1
        first = True
        while budget != 0:
            count = self.batch_size if budget < 0 else min(self.batch_size, budget)
            block = block_ms if (first and block_ms > 0) else None
            first = False
            reply = self._r.xread({self.keys.stream: self.last_id}, count=count, block=block)
            entries = _stream_entries(reply)
            if not entries:
                break
            pipe = self._r.pipeline(transaction=False)
            for _, fields in entries:
                pipe.hgetall(fields.get(b"key", b""))
            hashes = pipe.execute()
            for (sid, entry), h in zip(entries, hashes, strict=True):
                self.last_id = sid.decode()  # first: an exception in on_episode must not re-add it
                added += self._consume(entry, h)
            if budget > 0:
                budget -= len(entries)
            if len(entries) < count:
                break
        return added

    def _consume(self, entry: dict[bytes, bytes], h: dict[bytes, bytes]) -> int:
        n = _int(entry.get(b"n"))
        if self.last_n > 0 and n > self.last_n + 1:
            self.missed += n - self.last_n - 1
        self.last_n = max(self.last_n, n)
        key = entry.get(b"key", b"?").decode(errors="replace")
        if b"key" not in entry:
            self.corrupt += 1
            log.warning("replay stream entry without a key skipped: %s", entry)
            return 0
        if not h:
            self.missing += 1
            log.warning("replay entry %s: episode hash gone (trimmed before the mirror read it)", key)
            return 0
        try:
            rec = decode_episode(h)  # type: ignore[arg-type]
            if rec.actor_id != _int(entry.get(b"actor"), -1) or rec.seq != _int(entry.get(b"seq"), -1):
                raise WireError(f"header says ({rec.actor_id}, {rec.seq}), stream entry says {key}")
            out_of_bounds = episode_problem(rec, self.bounds)
            if out_of_bounds is not None:
                raise WireError(out_of_bounds)
        except (WireError, ValueError) as exc:
            self.corrupt += 1
            log.warning("replay entry %s skipped: corrupt episode: %s", key, exc)
            return 0
        problem = self._misfit(rec)
        if problem:
            self.rejected += 1
            log.warning("replay entry %s skipped: %s", key, problem)
            return 0
        if self.low_replay is not None:
            self.low_replay.add(rec.low)
        if self.meta_replay is not None:
            for tr in rec.meta:
                self.meta_replay.add(tr)
        self.synced += 1
        self.env_steps += rec.env_steps
        self.bytes += sum(len(v) for v in h.values())
        if self.on_episode is not None:
            self.on_episode(rec)
        return 1

    def _misfit(self, rec: EpisodeRecord) -> str | None:
        """Why `rec` does not fit the replays (checked before adding, so a bad one adds nothing)."""
        if self._low_dims is not None:
            d, low = self._low_dims, rec.low
            if low.length > d.max_len:
                return f"episode of {low.length} steps exceeds max_len {d.max_len}"
            want = {"obs": d.obs, "achieved": d.goal, "goals": d.goal, "actions": d.act}
            for name, dim in want.items():
                arr = getattr(low, name)
                if arr.ndim != 2 or arr.shape[1] != dim:
                    return f"low.{name} has shape {arr.shape}, the replay wants (*, {dim})"
        if self._meta_dims is not None:
            obs, window, goal = self._meta_dims
            want_shapes = {
                "obs": (obs,),
                "next_obs": (obs,),
                "cands": (window, goal),
                "next_cands": (window, goal),
                "mask": (window,),
                "next_mask": (window,),
            }
            for i, tr in enumerate(rec.meta):
                for name, shape in want_shapes.items():
                    got = np.shape(getattr(tr, name))
                    if got != shape:
                        return f"meta[{i}].{name} has shape {got}, the replay wants {shape}"
        return None

    def close(self) -> None:
        self._r.close()
