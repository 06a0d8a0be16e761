"""The meta double-DQN update in a second process, beside the SAC update (`learner_processes = 2`).

The paper updates both networks 50 times after each rollout (App. B). The meta policy and the
low-level policy share no parameters, so the two sets of gradient steps can run at the same time
on two cores. Threads cannot do that well here (each step is many small torch calls, and the
Python between them holds the GIL), so the meta steps run in a child process, `MetaWorker`:

- The learner's `LearnedMeta` stays the copy that acts, is saved in checkpoints and is served as
  weights. The worker holds a second copy that it updates, with its own Adam.
- An update phase: the learner draws its k meta batches (in the same order from the same
  generator as one process would), sends them with its current normaliser buffers and epsilon
  (`start_update`), runs its k SAC steps, then waits for the worker's reply (`finish_update`): the
  online and target parameters after the k meta steps and the last step's diagnostics, which it
  copies into its own `LearnedMeta`.
- Whenever the learner's copy changed by other means (new agent, `load_weights`, a resumed
  optimiser), `mark_dirty` makes the next phase send the whole state first (parameters, buffers,
  Adam moments and step); `pull` fetches the worker's Adam state back before a checkpoint.

The meta update draws no random numbers and runs on one torch thread in both processes, so the
weights after any number of phases equal those of the one-process update exactly
(`tests/test_meta_worker.py`).

Wire: the worker's stdin and stdout, one frame per message: an 8-byte big-endian length, a UTF-8
JSON header (`cmd`, and `steps`, `epsilon`, `stats` or `error`), another 8-byte length and a
safetensors payload of named tensors. No pickle crosses the process boundary. A malformed frame, an
unknown command or a failed step makes the worker reply `error` and exit non-zero; the learner then
raises `MetaWorkerError` with the worker's message. The worker exits when its stdin closes (the
learner closed it, or died). A worker that dies without a reply is replaced (`MetaWorker`).

    python -m silo.meta_worker '{"obs_dim": 21, "goal_dim": 3, "hidden": 128, "lr": 0.0003,
                                 "gamma_m": 0.99, "tau": 0.005, "torch_threads": 1}'
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import weakref
from typing import IO, Any

import numpy as np
import torch
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from silo.agents.meta import LearnedMeta
from silo.arrays import AnyArray

log = logging.getLogger(__name__)

MAX_HEADER_BYTES = 1 << 20
MAX_PAYLOAD_BYTES = 1 << 31
"""Frames larger than these are refused as malformed (50 meta batches of 256 are ~5 MB)."""

WORKER_CONFIG_KEYS = ("obs_dim", "goal_dim", "hidden", "lr", "gamma_m", "tau", "torch_threads")


class MetaWorkerError(RuntimeError):
    """The meta worker failed, sent a malformed frame, or exited; the message says which."""


class MetaWorkerDied(MetaWorkerError):
    """The meta worker's pipes closed: it exited or was killed (`MetaWorker` starts another)."""


# -- frames ------------------------------------------------------------------------------
def write_frame(stream: IO[bytes], header: dict[str, Any], tensors: dict[str, torch.Tensor] | None = None) -> None:
    """Write one frame (JSON header + safetensors payload) and flush."""
    head = json.dumps(header).encode()
    body = st_save({k: v.detach().contiguous() for k, v in (tensors or {}).items()})
    stream.write(len(head).to_bytes(8, "big") + head + len(body).to_bytes(8, "big") + body)
    stream.flush()


def _read_exact(stream: IO[bytes], n: int, what: str) -> bytes:
    chunks, left = [], n
    while left > 0:
        chunk = stream.read(left)
        if not chunk:
            raise EOFError(f"stream ended {left} bytes into the frame's {what}")
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def read_frame(stream: IO[bytes]) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Read one frame. EOFError if the stream ends before a frame starts or inside one;
    MetaWorkerError if a length is over its limit, the header is not a JSON object with a string
    `cmd`, or the payload is not safetensors."""
    first = stream.read(8)
    if not first:
        raise EOFError("stream closed")
    if len(first) < 8:
        first += _read_exact(stream, 8 - len(first), "header length")
    n_head = int.from_bytes(first, "big")
    if n_head > MAX_HEADER_BYTES:
        raise MetaWorkerError(f"malformed frame: header length {n_head} > {MAX_HEADER_BYTES}")
    try:
        header = json.loads(_read_exact(stream, n_head, "header"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise MetaWorkerError(f"malformed frame: header is not JSON ({err})") from err
    if not isinstance(header, dict) or not isinstance(header.get("cmd"), str):
        raise MetaWorkerError(f"malformed frame: header must be a JSON object with a string 'cmd', got {header!r:.200}")
    n_body = int.from_bytes(_read_exact(stream, 8, "payload length"), "big")
    if n_body > MAX_PAYLOAD_BYTES:
        raise MetaWorkerError(f"malformed frame: payload length {n_body} > {MAX_PAYLOAD_BYTES}")
    body = _read_exact(stream, n_body, "payload")
    try:
        tensors = st_load(body)
    except Exception as err:  # safetensors raises its own SafetensorError
        raise MetaWorkerError(f"malformed frame: payload is not safetensors ({err})") from err
    return header, tensors


# -- state -------------------------------------------------------------------------------
def full_state(meta: LearnedMeta) -> dict[str, torch.Tensor]:
    """Parameters and buffers (`m.` prefix) and Adam's per-parameter state (`opt.<i>.<name>`)."""
    out = {f"m.{k}": v for k, v in meta.state_dict().items()}
    for i, per_param in meta.opt.state_dict()["state"].items():
        for name, value in per_param.items():
            out[f"opt.{i}.{name}"] = value
    return out


def load_full_state(meta: LearnedMeta, tensors: dict[str, torch.Tensor]) -> None:
    """Inverse of `full_state`; the Adam hyper-parameters stay those `meta` was built with."""
    meta.load_state_dict({k[2:]: v for k, v in tensors.items() if k.startswith("m.")})
    load_optimizer_state(meta, tensors)


def load_optimizer_state(meta: LearnedMeta, tensors: dict[str, torch.Tensor]) -> None:
    """Load only the `opt.` part of `full_state` tensors into `meta.opt`."""
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith("opt."):
            _, i, name = key.split(".", 2)
            state.setdefault(int(i), {})[name] = value
    meta.opt.load_state_dict({"state": state, "param_groups": meta.opt.state_dict()["param_groups"]})


def _buffers(meta: LearnedMeta) -> dict[str, torch.Tensor]:
    return {f"b.{k}": v for k, v in meta.named_buffers()}


def _params(meta: LearnedMeta) -> dict[str, torch.Tensor]:
    return {f"p.{k}": v for k, v in meta.named_parameters()}


@torch.no_grad()
def _copy_in(targets: dict[str, torch.Tensor], tensors: dict[str, torch.Tensor], what: str) -> None:
    for key, dst in targets.items():
        if key not in tensors:
            raise MetaWorkerError(f"{what}: tensor {key!r} is missing")
        src = tensors[key]
        if src.shape != dst.shape or src.dtype != dst.dtype:
            raise MetaWorkerError(
                f"{what}: tensor {key!r} has shape {tuple(src.shape)} {src.dtype},"
                f" expected {tuple(dst.shape)} {dst.dtype}"
            )
        dst.copy_(src)


# -- the worker process ------------------------------------------------------------------
def serve(inp: IO[bytes], out: IO[bytes], meta: LearnedMeta) -> int:
    """Answer frames until `inp` closes (returns 0) or a frame fails (replies `error`, returns 1).

    Commands: `set` (load `full_state` tensors; no reply), `update` (copy the `b.` buffers, run
    `steps` meta updates on the `x.<key>` batches stacked (steps, B, ...), reply `p.` parameters and
    `stats`), `get` (reply `full_state`).
    """
    while True:
        try:
            header, tensors = read_frame(inp)
        except EOFError:
            return 0
        except MetaWorkerError as err:
            write_frame(out, {"cmd": "error", "error": str(err)})
            return 1
        try:
            cmd = header["cmd"]
            if cmd == "set":
                load_full_state(meta, tensors)
            elif cmd == "update":
                _copy_in(_buffers(meta), tensors, "update")
                meta.epsilon = float(header["epsilon"])
                steps = int(header["steps"])
                keys = [k[2:] for k in tensors if k.startswith("x.")]
                stats: dict[str, float] = {}
                for i in range(steps):
                    stats = meta.update({k: tensors[f"x.{k}"][i].numpy() for k in keys})
                write_frame(out, {"cmd": "updated", "stats": stats}, _params(meta))
            elif cmd == "get":
                write_frame(out, {"cmd": "state"}, full_state(meta))
            else:
                raise MetaWorkerError(f"unknown command {cmd!r}")
        except Exception as err:
            write_frame(out, {"cmd": "error", "error": f"{type(err).__name__}: {err}"})
            return 1


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m silo.meta_worker CONFIG_JSON", file=sys.stderr)
        return 2
    cfg = json.loads(args[0])
    missing = [k for k in WORKER_CONFIG_KEYS if k not in cfg]
    if missing:
        print(f"meta worker: config is missing {', '.join(missing)}", file=sys.stderr)
        return 2
    # The learner decides when to stop: a Ctrl-C or SIGTERM to the process group must not kill
    # the worker in the middle of a phase the learner is about to checkpoint. It exits on EOF.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    # The protocol owns the original stdout; anything else printed goes to stderr.
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    torch.set_num_threads(int(cfg["torch_threads"]))
    meta = LearnedMeta(
        int(cfg["obs_dim"]),
        int(cfg["goal_dim"]),
        int(cfg["hidden"]),
        float(cfg["lr"]),
        float(cfg["gamma_m"]),
        float(cfg["tau"]),
    )
    return serve(sys.stdin.buffer, out, meta)


# -- the learner's side ------------------------------------------------------------------
def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        try:
            if proc.stdin is not None:
                proc.stdin.close()
            proc.wait(timeout=10)
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()
            proc.wait()


class MetaWorker:
    """A child process that runs `meta`'s gradient steps; `meta` is the learner's own copy.

    A worker that dies (kill -9, the OOM killer: its pipes close) is started again, up to
    `max_restarts` times in a row without a finished phase: the new one gets the learner's copy
    (parameters, buffers, and the Adam state of the last `pull`, i.e. of the last checkpoint) and
    the phase under way is sent again, so the learner never sees the death. `restarts` counts them.
    A worker that replies `error` (a failed step, a malformed frame) is not restarted: that is
    raised as `MetaWorkerError`.
    """

    def __init__(
        self,
        meta: LearnedMeta,
        obs_dim: int,
        goal_dim: int,
        hidden: int,
        lr: float,
        torch_threads: int = 1,
        max_restarts: int = 3,
    ) -> None:
        self.meta = meta
        self.config = {
            "obs_dim": obs_dim,
            "goal_dim": goal_dim,
            "hidden": hidden,
            "lr": lr,
            "gamma_m": meta.gamma_m,
            "tau": meta.tau,
            "torch_threads": torch_threads,
        }
        self.max_restarts = max_restarts
        self.restarts = 0
        """Workers started again after the one before died."""
        self._in_a_row = 0
        self._phase: tuple[dict[str, Any], dict[str, torch.Tensor]] | None = None
        self._spawn()
        self.pending = False

    def _spawn(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "silo.meta_worker", json.dumps(self.config)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
        )
        self._finalizer = weakref.finalize(self, _stop, self.proc)
        self.dirty = True

    def _restart(self, err: MetaWorkerError) -> None:
        """Replace a dead worker by a new one (the learner's copy is sent before its next phase);
        re-raise `err` after `max_restarts` deaths in a row."""
        if self._in_a_row >= self.max_restarts:
            raise err
        self._in_a_row += 1
        self.restarts += 1
        log.warning("%s; starting a new meta worker (restart %d)", err, self.restarts)
        self._finalizer()
        self._spawn()

    def mark_dirty(self) -> None:
        """The learner's copy changed: send all of it before the next update."""
        self.dirty = True

    def _send(self, header: dict[str, Any], tensors: dict[str, torch.Tensor] | None = None) -> None:
        assert self.proc.stdin is not None
        try:
            write_frame(self.proc.stdin, header, tensors)
        except (BrokenPipeError, OSError) as err:
            raise self._died(f"could not send {header['cmd']!r} ({err})") from err

    def _receive(self, expect: str) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
        assert self.proc.stdout is not None
        try:
            header, tensors = read_frame(self.proc.stdout)
        except EOFError as err:
            raise self._died(f"no reply to {expect!r} ({err})") from err
        if header["cmd"] == "error":
            self.proc.wait(timeout=10)
            raise MetaWorkerError(f"meta worker (pid {self.proc.pid}) failed: {header.get('error')}")
        if header["cmd"] != expect:
            raise MetaWorkerError(f"meta worker replied {header['cmd']!r}, expected {expect!r}")
        return header, tensors

    def _died(self, what: str) -> MetaWorkerDied:
        try:
            code = self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            code = None
        return MetaWorkerDied(f"meta worker (pid {self.proc.pid}) exited with code {code}: {what}")

    def _send_phase(self) -> None:
        assert self._phase is not None
        if self.dirty:
            self._send({"cmd": "set"}, full_state(self.meta))
            self.dirty = False
        self._send(*self._phase)

    def start_update(self, batches: list[dict[str, AnyArray]]) -> None:
        """Send `len(batches)` meta batches (each as `MetaReplay.sample` returns) to be stepped on."""
        if self.pending:
            raise MetaWorkerError("start_update called twice without finish_update")
        stacked = {f"x.{k}": torch.from_numpy(np.stack([b[k] for b in batches])) for k in batches[0]}
        stacked.update(_buffers(self.meta))
        self._phase = ({"cmd": "update", "steps": len(batches), "epsilon": self.meta.epsilon}, stacked)
        while True:
            try:
                self._send_phase()
                break
            except MetaWorkerDied as err:
                self._restart(err)
        self.pending = True

    def finish_update(self) -> dict[str, float]:
        """Wait for the phase's reply; copy the new parameters into the learner's copy and return
        the last step's diagnostics."""
        if not self.pending:
            raise MetaWorkerError("finish_update called without start_update")
        self.pending = False
        while True:
            try:
                header, tensors = self._receive("updated")
                break
            except MetaWorkerDied as err:
                self._restart(err)
                self._resend()
        self._phase = None
        self._in_a_row = 0
        _copy_in(_params(self.meta), tensors, "meta worker reply")
        return {str(k): float(v) for k, v in header["stats"].items()}

    def _resend(self) -> None:
        while True:
            try:
                self._send_phase()
                return
            except MetaWorkerDied as err:
                self._restart(err)

    def pull(self) -> None:
        """Copy the worker's Adam state (moments and step) into the learner's copy. (Its parameters
        are already there after each phase; its buffers are the learner's, possibly older.)"""
        if self.pending:
            raise MetaWorkerError("pull called during an update phase")
        if self.dirty:
            return  # the learner's copy is newer; nothing to fetch
        try:
            self._send({"cmd": "get"})
            _, tensors = self._receive("state")
        except MetaWorkerDied as err:
            self._restart(err)  # the new worker starts from the learner's copy: nothing to fetch
            return
        load_optimizer_state(self.meta, tensors)

    def close(self) -> None:
        """Stop the worker (closes its stdin, waits, kills after 10 s)."""
        self._finalizer()


if __name__ == "__main__":
    sys.exit(main())
