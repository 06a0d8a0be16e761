"""In-memory replays: whole low-level episodes with HER at sample time, and meta transitions.

`EpisodeReplay` stores each low-level episode whole (up to `max_len` steps) in growable ring
arrays, so HER's "future" strategy can relabel a sampled step's goal with an achieved goal
from later in the same episode at sample time (paper App. B.3: p = 0.8). Capacity is counted
in episodes (paper: 1e5); the oldest episode is overwritten first.

`MetaReplay` stores meta transitions as flat rows (observation, candidate window, choice,
reward, next window, done): self-contained, so no lookup of the demonstration is needed.
Both are plain numpy; the distributed replay service mirrors Redis into the same classes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from silo.arrays import FloatArray


@dataclass(frozen=True)
class LowEpisode:
    """One environment episode of low-level experience.

    obs (T+1, obs_dim), achieved (T+1, goal_dim) = embedding of obs, goals (T, goal_dim) = the
    sub-goal active at each step, actions (T, act_dim); `terminated` is True if the env ended
    the episode early (a failure: the block fell), not for time-outs or reaching the demo end.
    """

    obs: FloatArray
    achieved: FloatArray
    goals: FloatArray
    actions: FloatArray
    terminated: bool = False

    def __post_init__(self) -> None:
        t = self.actions.shape[0]
        if t < 1 or self.obs.shape[0] != t + 1 or self.achieved.shape[0] != t + 1 or self.goals.shape[0] != t:
            raise ValueError(
                f"inconsistent episode shapes: obs {self.obs.shape}, achieved {self.achieved.shape}, "
                f"goals {self.goals.shape}, actions {self.actions.shape}"
            )
        for name in ("obs", "achieved", "goals", "actions"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"episode field {name!r} has non-finite values")

    @property
    def length(self) -> int:
        return int(self.actions.shape[0])


@dataclass(frozen=True)
class LowBatch:
    obs: FloatArray
    goals: FloatArray
    actions: FloatArray
    rewards: FloatArray
    next_obs: FloatArray
    dones: FloatArray


class _Growable:
    """Ring storage of named arrays that doubles its allocation up to `capacity` rows."""

    def __init__(self, capacity: int, shapes: dict[str, tuple[int, ...]], initial: int = 256) -> None:
        self.capacity = capacity
        self._shapes = shapes
        self._alloc = min(initial, capacity)
        self.data = {k: np.zeros((self._alloc, *s), dtype=np.float32) for k, s in shapes.items()}
        self.size = 0
        self.next = 0  # the oldest row, once full
        self.inserted = 0

    def _slot(self) -> int:
        """The row to write next: the next free row, or the oldest once at capacity."""
        if self.size < self.capacity:
            if self.size == self._alloc:
                self._alloc = min(2 * self._alloc, self.capacity)
                for k, arr in self.data.items():
                    grown = np.zeros((self._alloc, *self._shapes[k]), dtype=np.float32)
                    grown[: arr.shape[0]] = arr
                    self.data[k] = grown
            slot = self.size
            self.size += 1
        else:
            slot = self.next
            self.next = (self.next + 1) % self.capacity
        self.inserted += 1
        return slot

    def state(self) -> dict[str, FloatArray]:
        """The stored rows and ring counters as plain arrays (for `np.savez`, no pickle)."""
        out = {f"data.{k}": v[: self.size] for k, v in self.data.items()}
        out["counters"] = np.array([self.size, self.next, self.inserted, self.capacity], dtype=np.int64)
        return out

    def load_state(self, state: dict[str, FloatArray]) -> None:
        size, nxt, inserted, capacity = (int(x) for x in state["counters"])
        if capacity != self.capacity:
            raise ValueError(f"replay capacity {capacity} in the checkpoint, {self.capacity} configured")
        self._alloc = max(size, min(256, capacity))
        for k, shape in self._shapes.items():
            arr = np.zeros((self._alloc, *shape), dtype=np.float32)
            arr[:size] = state[f"data.{k}"]
            self.data[k] = arr
        self.size, self.next, self.inserted = size, nxt, inserted


class EpisodeReplay:
    """Low-level replay of whole episodes with HER 'future' relabeling at sample time."""

    def __init__(
        self, capacity: int, max_len: int, obs_dim: int, goal_dim: int, act_dim: int, threshold_m: float
    ) -> None:
        self.max_len, self.threshold_m = max_len, threshold_m
        self._store = _Growable(
            capacity,
            {
                "obs": (max_len + 1, obs_dim),
                "achieved": (max_len + 1, goal_dim),
                "goals": (max_len, goal_dim),
                "actions": (max_len, act_dim),
                "length": (),
                "terminated": (),
            },
        )

    def __len__(self) -> int:
        return self._store.size

    @property
    def inserted(self) -> int:
        return self._store.inserted

    @property
    def capacity(self) -> int:
        return self._store.capacity

    def achieved(self, slot: int) -> FloatArray:
        """A copy of the achieved goals (T+1, goal_dim) of the episode in `slot`."""
        if not 0 <= slot < len(self):
            raise IndexError(f"achieved: slot {slot} is not a stored episode (0..{len(self) - 1})")
        return self._store.data["achieved"][slot, : int(self._store.data["length"][slot]) + 1].copy()

    @property
    def num_steps(self) -> int:
        return int(self._store.data["length"][: self._store.size].sum())

    def state(self) -> dict[str, FloatArray]:
        return self._store.state()

    def load_state(self, state: dict[str, FloatArray]) -> None:
        self._store.load_state(state)

    def add(self, ep: LowEpisode) -> int:
        """Store `ep` (overwriting the oldest episode once full); returns the slot it went to."""
        if ep.length > self.max_len:
            raise ValueError(f"episode of {ep.length} steps exceeds max_len {self.max_len}")
        slot = self._store._slot()
        d, t = self._store.data, ep.length
        d["obs"][slot, : t + 1] = ep.obs
        d["achieved"][slot, : t + 1] = ep.achieved
        d["goals"][slot, :t] = ep.goals
        d["actions"][slot, :t] = ep.actions
        d["length"][slot] = t
        d["terminated"][slot] = float(ep.terminated)
        return slot

    def relabel_achieved(self, slot: int, achieved: FloatArray) -> None:
        """Replace the achieved goals (T+1, goal_dim) of the episode in `slot` (a refreshed embedding)."""
        d = self._store.data
        if not 0 <= slot < len(self):
            raise IndexError(f"relabel_achieved: slot {slot} is not a stored episode (0..{len(self) - 1})")
        t = int(d["length"][slot])
        if achieved.shape != (t + 1, d["achieved"].shape[-1]) or not np.all(np.isfinite(achieved)):
            raise ValueError(
                f"relabel_achieved: expected finite ({t + 1}, {d['achieved'].shape[-1]}), got {achieved.shape}"
            )
        d["achieved"][slot, : t + 1] = achieved

    def sample(self, batch_size: int, her_p: float, rng: np.random.Generator) -> LowBatch:
        """Sample steps uniformly over stored steps; relabel each goal with prob `her_p`.

        Reward is 0 and done=1 when the next achieved goal is within `threshold_m` of the
        (possibly relabeled) goal, else -1 and done=0. The last step of a `terminated` episode
        gets the early-termination penalty -(max_len - length) - 1 and done=1 (App. A.4), so
        ending an episode early is never cheaper than staying alive.
        """
        if len(self) == 0:
            raise ValueError("cannot sample from an empty replay")
        d = self._store.data
        lengths = d["length"][: len(self)].astype(np.int64)
        ep = rng.choice(len(self), size=batch_size, p=lengths / lengths.sum())
        length = lengths[ep]
        t = (rng.random(batch_size) * length).astype(np.int64)
        goals = d["goals"][ep, t].copy()
        relabel = rng.random(batch_size) < her_p
        future = t + 1 + (rng.random(batch_size) * (length - t)).astype(np.int64)  # in [t+1, length]
        goals[relabel] = d["achieved"][ep[relabel], future[relabel]]
        next_ag = d["achieved"][ep, t + 1]
        success = np.linalg.norm(next_ag - goals, axis=-1) < self.threshold_m
        rewards = np.where(success, 0.0, -1.0).astype(np.float32)
        dones = success.astype(np.float32)
        last_fail = (d["terminated"][ep] > 0) & (t == length - 1) & ~success
        rewards[last_fail] = -(self.max_len - length[last_fail]) - 1.0
        dones[last_fail] = 1.0
        return LowBatch(
            obs=d["obs"][ep, t],
            goals=goals,
            actions=d["actions"][ep, t],
            rewards=rewards,
            next_obs=d["obs"][ep, t + 1],
            dones=dones,
        )


@dataclass(frozen=True)
class MetaTransition:
    """(o_t0, window, choice, reward, o_t, next window, done) of Algorithm 1, line 11.

    cands/next_cands (w, goal_dim) hold the window's demo frames (zeros past the demo's end),
    masks (w,) are 1 for real frames; `choice` indexes cands.
    """

    obs: FloatArray
    cands: FloatArray
    mask: FloatArray
    choice: int
    reward: float
    next_obs: FloatArray
    next_cands: FloatArray
    next_mask: FloatArray
    done: bool


class MetaReplay:
    """Flat replay of meta transitions, sampled uniformly."""

    def __init__(self, capacity: int, window: int, obs_dim: int, goal_dim: int) -> None:
        self._store = _Growable(
            capacity,
            {
                "obs": (obs_dim,),
                "cands": (window, goal_dim),
                "mask": (window,),
                "choice": (),
                "reward": (),
                "next_obs": (obs_dim,),
                "next_cands": (window, goal_dim),
                "next_mask": (window,),
                "done": (),
            },
        )

    def __len__(self) -> int:
        return self._store.size

    def state(self) -> dict[str, FloatArray]:
        return self._store.state()

    def load_state(self, state: dict[str, FloatArray]) -> None:
        self._store.load_state(state)

    def add(self, tr: MetaTransition) -> None:
        slot = self._store._slot()
        d = self._store.data
        for k in ("obs", "cands", "mask", "next_obs", "next_cands", "next_mask"):
            d[k][slot] = getattr(tr, k)
        d["choice"][slot], d["reward"][slot], d["done"][slot] = tr.choice, tr.reward, float(tr.done)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, FloatArray]:
        if len(self) == 0:
            raise ValueError("cannot sample from an empty replay")
        idx = rng.integers(0, len(self), size=batch_size)
        return {k: v[idx] for k, v in self._store.data.items()}
