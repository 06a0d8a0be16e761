"""`learner_processes = 2` (the meta steps in a child process, `silo.meta_worker`): exactly the
one-process numbers through updates, new episodes, checkpoints and resumes; clear errors for a
malformed frame or a dead worker. (A Ctrl-C to a run with a worker: `tests/test_resume.py`.)"""

from __future__ import annotations

import copy
import io
from pathlib import Path

import pytest
import torch

from silo.agent import SiloAgent
from silo.agents.meta import LearnedMeta
from silo.checkpoint import load_checkpoint, save_checkpoint
from silo.config import TrainConfig
from silo.meta_worker import MetaWorkerError, full_state, read_frame, serve, write_frame
from silo.testing.runs import add_random_episodes

OBS, ACT, T, W = 8, 2, 20, 5


def add_episodes(agent: SiloAgent, n: int, seed: int) -> None:
    add_random_episodes(agent, n, seed, W)


def make(processes: int, episodes: int = 10) -> SiloAgent:
    cfg = TrainConfig(meta="learned", batch_size=32, hidden=32, updates_per_episode=7, learner_processes=processes)
    agent = SiloAgent(cfg, OBS, ACT, T)
    add_episodes(agent, episodes, 0)
    return agent


def assert_same(one: SiloAgent, two: SiloAgent) -> None:
    w1, w2 = one.weights(), two.weights()
    assert w1.keys() == w2.keys()
    for k in w1:
        assert torch.equal(w1[k], w2[k]), k
    o1, o2 = one.optimizer_state()["meta"]["state"], two.optimizer_state()["meta"]["state"]
    assert o1.keys() == o2.keys() and len(o1) > 0
    for i in o1:
        for name in o1[i]:
            assert torch.equal(o1[i][name], o2[i][name]), (i, name)


def test_two_learner_processes_give_the_same_weights_stats_and_adam_state() -> None:
    one, two = make(1), make(2)
    try:
        for phase, steps in enumerate([None, 1, 13, None]):
            torch.manual_seed(phase)  # SAC's draws come from torch's global generator: the same for both
            s1 = one.update(steps)
            torch.manual_seed(phase)
            s2 = two.update(steps)
            assert s1 == s2 and "meta/q_loss" in s1
            add_episodes(one, 2, 100 + phase)  # new episodes move the meta normalisers between phases
            add_episodes(two, 2, 100 + phase)
        assert one.updates == two.updates == 7 + 1 + 13 + 7
        assert two._meta_worker is not None and one._meta_worker is None
        assert_same(one, two)
    finally:
        two.close()


def test_checkpoint_and_resume_with_a_worker_match_one_process(tmp_path: Path) -> None:
    one, two, resumed = make(1), make(2), make(2, episodes=0)
    try:
        torch.manual_seed(3)
        one.update()
        torch.manual_seed(3)
        two.update()
        save_checkpoint(two, tmp_path / "ck")  # pulls the worker's Adam state
        load_checkpoint(resumed, tmp_path / "ck")
        for agent in (one, resumed):
            torch.manual_seed(4)
            agent.update(9)
        assert_same(one, resumed)
        # weights loaded into an agent whose worker is already running reach that worker
        two.load_weights(one.weights())
        two.load_optimizer_state(copy.deepcopy(one.optimizer_state()))  # torch would alias the tensors
        two.rng.bit_generator.state = one.rng.bit_generator.state
        for agent in (one, two):
            torch.manual_seed(5)
            agent.update(4)
        assert_same(one, two)
    finally:
        two.close()
        resumed.close()


def test_a_worker_that_keeps_dying_is_a_clear_error() -> None:
    agent = make(2)
    try:
        agent.update(1)
        worker = agent._meta_worker
        assert worker is not None
        worker.max_restarts = 0  # no replacement: the death itself is the error
        worker.proc.kill()
        worker.proc.wait()
        with pytest.raises(MetaWorkerError, match=r"meta worker \(pid \d+\) exited with code -9"):
            agent.update(1)
    finally:
        agent.close()


def test_a_killed_worker_is_replaced_from_the_learners_state_and_counted() -> None:
    """kill -9 of the worker between phases and inside one: the update goes on with a new worker
    that starts from the learner's copy; after a `pull` (a checkpoint) that copy is complete, so
    the numbers stay exactly the one-process ones."""
    one, two = make(1), make(2)
    try:
        for agent in (one, two):
            torch.manual_seed(0)
            agent.update(3)
            agent.optimizer_state()  # a checkpoint: the worker's Adam state into the learner's copy
        worker = two._meta_worker
        assert worker is not None
        first = worker.proc.pid
        worker.proc.kill()
        worker.proc.wait()
        for agent in (one, two):
            torch.manual_seed(1)
            agent.update(4)
        assert worker.proc.pid != first and worker.restarts == 1 and two.meta_worker_restarts == 1
        assert_same(one, two)
        # killed while it works on a phase: the phase is sent again to the next worker
        for agent in (one, two):
            agent.optimizer_state()
        second = worker.proc.pid
        low = two.low.update

        def kill_then_update(batch: dict) -> dict:
            if worker.proc.pid == second:
                worker.proc.kill()
                worker.proc.wait()
            return low(batch)

        two.low.update = kill_then_update  # type: ignore[method-assign]
        for agent in (one, two):
            torch.manual_seed(2)
            agent.update(2)
        assert worker.restarts == 2 and two.meta_worker_restarts == 2
        assert_same(one, two)
    finally:
        two.close()
    assert two.meta_worker_restarts == 2  # counted past the worker's close


def test_close_stops_the_worker_and_a_later_update_starts_another() -> None:
    agent = make(2)
    agent.update(1)
    worker = agent._meta_worker
    assert worker is not None
    agent.close()
    assert worker.proc.poll() == 0  # exited cleanly on EOF
    agent.update(1)
    assert agent._meta_worker is not None and agent._meta_worker.proc.pid != worker.proc.pid
    agent.close()


def frame(header: dict, tensors: dict[str, torch.Tensor] | None = None) -> bytes:
    buf = io.BytesIO()
    write_frame(buf, header, tensors)
    return buf.getvalue()


def serve_bytes(data: bytes) -> tuple[int, list[dict]]:
    out = io.BytesIO()
    code = serve(io.BytesIO(data), out, LearnedMeta(OBS, 3, 16))
    out.seek(0)
    replies = []
    while True:
        try:
            replies.append(read_frame(out)[0])
        except EOFError:
            return code, replies


BAD_FRAMES = [
    ("header length over the limit", (1 << 40).to_bytes(8, "big"), "header length"),
    ("header not JSON", (5).to_bytes(8, "big") + b"{nope", "not JSON"),
    ("header without cmd", (2).to_bytes(8, "big") + b"{}" + (0).to_bytes(8, "big"), "string 'cmd'"),
    (
        "payload not safetensors",
        (13).to_bytes(8, "big") + b'{"cmd":"get"}' + (3).to_bytes(8, "big") + b"abc",
        "safetensors",
    ),
    ("unknown command", frame({"cmd": "train"}), "unknown command 'train'"),
    ("update without buffers", frame({"cmd": "update", "steps": 1, "epsilon": 0.5}), "is missing"),
]


@pytest.mark.parametrize("name,data,message", BAD_FRAMES, ids=[b[0] for b in BAD_FRAMES])
def test_a_malformed_frame_gets_an_error_reply_and_a_non_zero_exit(name: str, data: bytes, message: str) -> None:
    code, replies = serve_bytes(data)
    assert code == 1
    assert len(replies) == 1 and replies[0]["cmd"] == "error" and message in replies[0]["error"]


def test_a_wrong_shape_is_named() -> None:
    meta = LearnedMeta(OBS, 3, 16)
    tensors = {f"b.{k}": v for k, v in meta.named_buffers()}
    tensors["b.q.inputs.obs_norm.mean"] = torch.zeros(OBS + 1)
    code, replies = serve_bytes(frame({"cmd": "update", "steps": 0, "epsilon": 0.1}, tensors))
    assert code == 1 and "'b.q.inputs.obs_norm.mean' has shape (9,)" in replies[0]["error"]


def test_get_returns_the_state_and_eof_ends_the_worker_cleanly() -> None:
    code, replies = serve_bytes(frame({"cmd": "get"}))
    assert code == 0 and [r["cmd"] for r in replies] == ["state"]
    out = io.BytesIO()
    meta = LearnedMeta(OBS, 3, 16)
    serve(io.BytesIO(frame({"cmd": "get"})), out, meta)
    out.seek(0)
    _, tensors = read_frame(out)
    assert tensors.keys() == full_state(meta).keys()


@pytest.mark.parametrize(
    "fields,message",
    [
        ({"learner_processes": 3}, "learner_processes must be 1 or 2"),
        ({"learner_processes": 2, "learner_threads": 2}, "one or the other"),
    ],
)
def test_learner_processes_config_is_checked(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        TrainConfig(**fields)
