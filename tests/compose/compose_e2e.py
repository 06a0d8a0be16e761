"""`make compose-test`: docker-compose.yml end to end on a real Docker engine, offline.

    python tests/compose/compose_e2e.py [--keep] [--torch-wheel PATH]

What it does, in order (each step timed; a summary is printed at the end):

1. engine: uses the engine `docker info` reaches (DOCKER_HOST or the default socket); when none
   answers it starts a private `dockerd` (data root in the cache folder, so images survive) and
   stops only that one at the end;
2. stand-ins for python:3.11-slim-bookworm, redis:7.2 and prom/prometheus from Debian packages
   (`tests/compose/standins.py`; cached by recipe hash);
3. `docker-compose build`: the SILO image from the real deploy/Dockerfile, through the build
   overrides (SILO_BASE_IMAGE, SILO_TORCH_SPEC: a torch wheel from disk when one is found);
   checks that the runtime image holds no compiler and no dev tools, and records its size;
4. `docker-compose up -d --scale actors=2` (every service but grafana, which has no Debian
   package) with a small run, then checks through the real interfaces: env steps grow in
   Prometheus' HTTP API and every SILO target is up; `ray job submit` through the published
   dashboard port with RAY_AUTH_TOKEN succeeds and without it fails; the learner's gRPC weight
   service answers only with the token; Redis refuses a client without the password;
   `docker kill` of an actor container and of the learner container, and a crash of the learner
   (SIGKILL of its driver), are survived with every acknowledged episode still in Redis and
   consumed by the learner; `stop` + `up` resumes; one periodic evaluation; the Grafana
   dashboard's queries name only metrics the stack exported; a finished run is left alone by
   `up` (one `final` row); `down -v` leaves no container, volume or network of the project.

Needs root (debootstrap, dockerd), docker-compose, the docker CLI and the project's venv (the
test uses its `ray` CLI, redis-py and the gRPC client). Exits 1 with the failed check's message.
"""

from __future__ import annotations

import argparse
import csv
import glob
import io
import json
import os
import re
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, TypeVar

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from standins import ensure_standins  # noqa: E402

T = TypeVar("T")
PROJECT = "silo-compose-test"
IMAGE = "silo-compose-test:latest"
CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "silo-compose-test"
TASK = "obstacle-push"
ACTORS = 2
# A small, fast run: few updates per episode, short warm-up, an evaluation every 600 env steps,
# a checkpoint every 15 s of wall clock.
TRAIN_ARGS = (
    "--updates-per-episode 4 --batch-size 32 --hidden 64 --warmup-episodes 2 --random-action-episodes 2 "
    "--eval-every 600 --eval-num 2 --checkpoint-every-s 15"
)
STEPS_UNREACHED = 1_000_000
SERVICES = ["redis", "ray-head", "actors", "learner", "prometheus"]


class CheckFailed(RuntimeError):
    """A check of the stack failed (the message says which and why)."""


# -- small helpers ---------------------------------------------------------------------------------
class Summary:
    """Named timings and outcomes, printed at the end."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, str]] = []
        self.t0 = time.monotonic()

    @contextmanager
    def step(self, name: str) -> Iterator[list[str]]:
        note: list[str] = []
        print(f"== {name}", flush=True)
        t = time.monotonic()
        try:
            yield note
        except BaseException:
            self.rows.append((name, time.monotonic() - t, "FAILED"))
            raise
        self.rows.append((name, time.monotonic() - t, "; ".join(note)))
        print(f"   ok in {time.monotonic() - t:.1f} s {'; '.join(note)}", flush=True)

    def print(self) -> None:
        print("\ncompose-test summary")
        for name, secs, note in self.rows:
            print(f"  {secs:7.1f} s  {name}{': ' + note if note else ''}")
        print(f"  {time.monotonic() - self.t0:7.1f} s  total")


def wait_for(what: str, fn: Callable[[], T | None], timeout_s: float, every_s: float = 2.0) -> T:
    """Poll `fn` until it returns something truthy; CheckFailed after `timeout_s`."""
    deadline = time.monotonic() + timeout_s
    last_error = ""
    while time.monotonic() < deadline:
        try:
            value = fn()
            if value:
                return value
        except Exception as exc:  # a service still starting: keep polling
            last_error = f" (last error: {type(exc).__name__}: {exc})"
        time.sleep(every_s)
    raise CheckFailed(f"timed out after {timeout_s:.0f} s waiting for {what}{last_error}")


def check(cond: bool, message: str) -> None:
    if not cond:
        raise CheckFailed(message)


def run(cmd: list[str], env: dict[str, str] | None = None, timeout_s: float = 600, ok: bool = True) -> str:
    done = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, check=False)
    if ok and done.returncode != 0:
        raise CheckFailed(
            f"{' '.join(cmd[:4])} ... exited {done.returncode}:\n{done.stdout[-3000:]}{done.stderr[-3000:]}"
        )
    return done.stdout + done.stderr


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# -- the engine ------------------------------------------------------------------------------------
def _engine_answers(env: dict[str, str]) -> bool:
    done = subprocess.run(["docker", "info", "-f", "{{.ServerVersion}}"], env=env, capture_output=True, check=False)
    return done.returncode == 0


@contextmanager
def docker_engine() -> Iterator[str]:
    """Yields a description of the engine; starts (and then stops) a private dockerd if none answers."""
    os.environ.setdefault("DOCKER_BUILDKIT", "0")  # the classic builder: host-network builds on any engine
    if _engine_answers(dict(os.environ)):
        yield f"existing engine ({os.environ.get('DOCKER_HOST', 'default socket')})"
        return
    if shutil.which("dockerd") is None:
        raise CheckFailed("no Docker engine answers and dockerd is missing (apt-get install docker.io)")
    run_dir = Path(tempfile.mkdtemp(prefix="silo-dockerd-"))
    sock = run_dir / "docker.sock"
    data = CACHE / "docker"
    data.mkdir(parents=True, exist_ok=True)
    log = (run_dir / "dockerd.log").open("wb")
    # no iptables / default bridge: the stack needs only its compose network and loopback ports
    proc = subprocess.Popen(
        [
            "dockerd",
            "--iptables=false",
            "--ip6tables=false",
            "--bridge=none",
            "--data-root",
            str(data),
            "--exec-root",
            str(run_dir / "exec"),
            "--pidfile",
            str(run_dir / "docker.pid"),
            "-H",
            f"unix://{sock}",
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    os.environ["DOCKER_HOST"] = f"unix://{sock}"
    try:
        wait_for("the private dockerd", lambda: proc.poll() is None and _engine_answers(dict(os.environ)), 60, 1)
        yield f"private dockerd (pid {proc.pid}, data root {data})"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
        shutil.rmtree(run_dir, ignore_errors=True)


# -- the stack -------------------------------------------------------------------------------------
class Stack:
    """docker-compose with the test's environment, plus the interfaces the checks use."""

    def __init__(self, env: dict[str, str], compose: str) -> None:
        self.env = env
        self.compose_exe = compose
        self.prom = f"http://127.0.0.1:{env['SILO_PROMETHEUS_PORT']}"
        self.dashboard = f"http://127.0.0.1:{env['SILO_RAY_DASHBOARD_PORT']}"

    def compose(self, *args: str, timeout_s: float = 1800, env: dict[str, str] | None = None) -> str:
        return run([self.compose_exe, *args], env={**self.env, **(env or {})}, timeout_s=timeout_s)

    def up(self, env: dict[str, str] | None = None) -> str:
        """The README's `docker-compose up -d --scale actors=2`, without grafana (no offline image)."""
        return self.compose("up", "-d", "--scale", f"actors={ACTORS}", *SERVICES, env=env)

    def ids(self, service: str) -> list[str]:
        return self.compose("ps", "-q", service).split()

    def inspect(self, cid: str, fmt: str) -> str:
        return run(["docker", "inspect", "-f", fmt, cid]).strip()

    def ip(self, service: str) -> str:
        cid = self.ids(service)[0]
        return self.inspect(cid, "{{range .NetworkSettings.Networks}}{{.IPAddress}}{{end}}")

    def read_run_file(self, name: str) -> str:
        """A file of the run folder, read from the `runs` volume by a one-off container."""
        out = subprocess.run(
            [
                "docker",
                "run",
                "--rm",
                "-v",
                f"{PROJECT}_runs:/runs:ro",
                "--entrypoint",
                "cat",
                IMAGE,
                f"/runs/{TASK}/{name}",
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        return out.stdout if out.returncode == 0 else ""

    def redis(self) -> Any:
        import redis

        return redis.Redis(
            host=self.ip("redis"), port=6379, password=self.env["SILO_REDIS_PASSWORD"], socket_timeout=10
        )

    def progress(self) -> dict[str, float]:
        from silo.distributed.control import ControlPlane

        return ControlPlane(self.redis()).progress()

    def stored(self) -> set[tuple[int, int]]:
        from silo.distributed.replay_redis import stored_seqs

        return {(a, s) for a, seqs in stored_seqs(self.redis()).items() for s in seqs}

    def prom_query(self, expr: str) -> list[dict[str, Any]]:
        url = f"{self.prom}/api/v1/query?" + urllib.parse.urlencode({"query": expr})
        with urllib.request.urlopen(url, timeout=10) as r:
            body = json.load(r)
        if body.get("status") != "success":
            raise CheckFailed(f"Prometheus refused {expr!r}: {body}")
        result: list[dict[str, Any]] = body["data"]["result"]
        return result

    def prom_value(self, expr: str) -> float | None:
        result = self.prom_query(expr)
        return max(float(r["value"][1]) for r in result) if result else None

    def prom_get(self, path: str) -> Any:
        with urllib.request.urlopen(f"{self.prom}{path}", timeout=10) as r:
            return json.load(r)


def _learner_env_steps(stack: Stack) -> float:
    return float(stack.progress().get("env_steps", 0))


def _metrics_rows(stack: Stack) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(stack.read_run_file("metrics.csv"))))


# -- the checks ------------------------------------------------------------------------------------
def check_image(note: list[str]) -> None:
    size = int(run(["docker", "image", "inspect", "-f", "{{.Size}}", IMAGE]).strip())
    note.append(f"image {size / 1e9:.2f} GB")
    probe = (
        "for t in gcc cc g++ make ld; do command -v $t && exit 1; done; "
        "python -c 'import importlib.util as u, sys; "
        'sys.exit(any(u.find_spec(m) for m in ("ruff", "mypy", "grpc_tools")))\' || exit 2; '
        "python -c 'import silo._proto.silo.v1.weights_pb2, services.train, ray' || exit 3"
    )
    out = subprocess.run(
        ["docker", "run", "--rm", "--entrypoint", "sh", IMAGE, "-c", probe], capture_output=True, text=True
    )
    check(
        out.returncode == 0,
        f"runtime image check failed (1 compiler, 2 dev tool, 3 import): rc {out.returncode} {out.stdout}{out.stderr}",
    )
    note.append("no compiler, no ruff/mypy/grpcio-tools (pytest only as robosuite's requirement)")


def check_training(stack: Stack, note: list[str]) -> None:
    first = wait_for(
        "Prometheus to report silo_learner_env_steps_total",
        lambda: stack.prom_value("silo_learner_env_steps_total"),
        600,
    )
    later = wait_for(
        "env steps to grow in Prometheus",
        lambda: (v := stack.prom_value("silo_learner_env_steps_total")) is not None and v > first and v,
        600,
        5,
    )
    note.append(f"env steps {first:.0f} -> {later:.0f} (Prometheus)")
    want = {"learner", "replay", "evaluator", *(f"actor-{i}" for i in range(ACTORS))}

    def all_up() -> bool:
        targets = stack.prom_get("/api/v1/targets")["data"]["activeTargets"]
        up = {t["labels"].get("role") for t in targets if t["labels"].get("job") == "silo" and t["health"] == "up"}
        return want <= up

    wait_for(f"every SILO target up in Prometheus ({sorted(want)})", all_up, 600, 5)
    note.append(f"{len(want)} SILO targets up")


def check_ray_job(stack: Stack, note: list[str]) -> None:
    ray = str(Path(sys.executable).parent / "ray")
    cmd = [ray, "job", "submit", "--address", stack.dashboard, "--", "python", "-m", "services.train", "--help"]
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    with tempfile.TemporaryDirectory() as home:  # no ~/.ray/auth_token either
        env["HOME"] = home
        with_token = subprocess.run(
            cmd, env={**env, "RAY_AUTH_TOKEN": stack.env["RAY_AUTH_TOKEN"]}, capture_output=True, text=True, timeout=300
        )
        check(
            with_token.returncode == 0,
            f"ray job submit with the token failed:\n{with_token.stdout[-2000:]}{with_token.stderr[-2000:]}",
        )
        check(
            "--auto-resume" in with_token.stdout,
            f"the job did not run the image's services.train:\n{with_token.stdout[-2000:]}",
        )
        without = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        check(without.returncode != 0, "ray job submit without a token succeeded")
        text = (without.stdout + without.stderr).lower()
        check(
            "token" in text or "authenticat" in text,
            f"ray job submit without a token failed for another reason:\n{text[-2000:]}",
        )
    note.append("with token: job SUCCEEDED; without: refused")


def check_grpc(stack: Stack, note: list[str]) -> None:
    import grpc

    from silo.distributed.weights_client import WeightClient

    target = f"{stack.ip('learner')}:50051"
    with WeightClient(target, token=stack.env["SILO_GRPC_TOKEN"]) as good:
        status = good.status()
    check(status.env_steps > 0 and status.task == TASK, f"weight service status looks wrong: {status}")
    for token in ("", "wrong-" + secrets.token_hex(4)):
        with WeightClient(target, token=token) as bad:
            try:
                bad.status()
            except grpc.RpcError as exc:
                check(exc.code() == grpc.StatusCode.UNAUTHENTICATED, f"expected UNAUTHENTICATED, got {exc.code()}")
            else:
                raise CheckFailed(f"the weight service answered a client with token {token!r}")
    note.append(
        f"GetStatus with token: version {status.version}, env steps {status.env_steps}; no/wrong token: UNAUTHENTICATED"
    )


def check_redis_auth(stack: Stack, note: list[str]) -> None:
    import redis

    anon = redis.Redis(host=stack.ip("redis"), port=6379, socket_timeout=10)
    try:
        anon.ping()
    except redis.AuthenticationError as exc:
        note.append(f"no password: {exc}")
    else:
        raise CheckFailed("Redis answered PING without a password")
    check(stack.redis().ping() is True, "Redis refused the password")


def _episodes_kept(stack: Stack, before: set[tuple[int, int]], what: str) -> str:
    """Every (actor, seq) stored before is still in Redis, and the learner has consumed at least as many."""
    after = stack.stored()
    lost = before - after
    check(not lost, f"{what}: {len(lost)} acknowledged episodes are gone from Redis, e.g. {sorted(lost)[:5]}")
    consumed = wait_for(
        f"{what}: the learner to consume the {len(before)} episodes stored before",
        lambda: (n := stack.progress().get("episodes", 0)) >= len(before) and n,
        600,
        3,
    )
    return f"{len(before)} episodes stored before, all still in Redis, learner consumed {consumed:.0f}"


def check_kill_actor(stack: Stack, note: list[str]) -> None:
    cid = stack.ids("actors")[-1]
    before = stack.stored()
    steps0 = _learner_env_steps(stack)
    run(["docker", "kill", cid])
    time.sleep(5)
    check(stack.inspect(cid, "{{.State.Running}}") == "false", "the killed actor container is running again")
    wait_for("env steps to grow with one actor container", lambda: _learner_env_steps(stack) > steps0 + 100, 600, 5)
    note.append("Docker does not restart a killed container; the other node's actors kept training")
    stack.up()
    check(stack.inspect(cid, "{{.State.Running}}") == "true", "`up` did not start the killed actor container")
    wait_for(
        "Ray to place the actors on the restarted node (every actor target up)",
        lambda: all(stack.prom_value(f'up{{job="silo",role="actor-{i}"}}') == 1.0 for i in range(ACTORS)),
        600,
        5,
    )
    note.append("`up` started it, Ray restarted its actors there")
    note.append(_episodes_kept(stack, before, "actor kill"))


def _resumes(stack: Stack) -> list[dict[str, Any]]:
    return [json.loads(line) for line in stack.read_run_file("resume.jsonl").splitlines() if line.strip()]


def _wait_resumed(stack: Stack, n_resumes: int, steps_before: float, what: str) -> str:
    wait_for(f"{what}: a new line in resume.jsonl", lambda: len(_resumes(stack)) > n_resumes, 900, 5)
    last = _resumes(stack)[-1]
    wait_for(
        f"{what}: env steps past the {steps_before:.0f} before",
        lambda: _learner_env_steps(stack) > steps_before,
        900,
        5,
    )
    at = f"env step {last.get('env_steps', '?')} / update {last.get('updates', '?')}"
    return f"resumed at {at} (was {steps_before:.0f} steps)"


def check_kill_learner(stack: Stack, note: list[str]) -> None:
    cid = stack.ids("learner")[0]
    before = stack.stored()
    progress = stack.progress()
    n_resumes = len(_resumes(stack))
    run(["docker", "kill", cid])
    time.sleep(8)
    check(stack.inspect(cid, "{{.State.Running}}") == "false", "Docker restarted a container it was told to kill")
    note.append(
        f"killed at env step {progress.get('env_steps', 0):.0f} / update {progress.get('updates', 0):.0f}; "
        "Docker left it exited"
    )
    stack.up()
    note.append("`up` started it: " + _wait_resumed(stack, n_resumes, progress.get("env_steps", 0), "learner kill"))
    note.append(_episodes_kept(stack, before, "learner kill"))


def check_learner_crash(stack: Stack, note: list[str]) -> None:
    cid = stack.ids("learner")[0]
    restarts = int(stack.inspect(cid, "{{.RestartCount}}"))
    pid = int(stack.inspect(cid, "{{.State.Pid}}"))  # tini
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    drivers = [c for c in children if b"services.train" in Path(f"/proc/{c}/cmdline").read_bytes()]
    check(len(drivers) == 1, f"expected one services.train child of the learner container's init: {children}")
    before = stack.stored()
    steps = _learner_env_steps(stack)
    n_resumes = len(_resumes(stack))
    os.kill(int(drivers[0]), signal.SIGKILL)  # the driver, as the kernel's OOM killer would
    wait_for(
        "Docker to restart the crashed learner container",
        lambda: int(stack.inspect(cid, "{{.RestartCount}}")) > restarts,
        120,
        2,
    )
    note.append("driver SIGKILLed: Docker restarted the container (restart: on-failure)")
    note.append(_wait_resumed(stack, n_resumes, steps, "learner crash"))
    note.append(_episodes_kept(stack, before, "learner crash"))


def check_stop_up(stack: Stack, note: list[str]) -> None:
    before = stack.stored()
    steps = _learner_env_steps(stack)
    n_resumes = len(_resumes(stack))
    stack.compose("stop")
    running = run(["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={PROJECT}"]).split()
    check(not running, f"containers still running after stop: {running}")
    stack.up()
    note.append(_wait_resumed(stack, n_resumes, steps, "stop + up"))
    note.append(_episodes_kept(stack, before, "stop + up"))


def check_evaluation(stack: Stack, note: list[str]) -> None:
    rate = wait_for(
        "a periodic evaluation in Prometheus (silo_eval_runs_total > 0)",
        lambda: (v := stack.prom_value("silo_eval_runs_total")) is not None and v > 0 and v,
        1200,
        10,
    )
    rows = wait_for(
        "an evaluator row in metrics.csv",
        lambda: [r for r in _metrics_rows(stack) if r.get("source") == "evaluator"],
        120,
        5,
    )
    note.append(f"{rate:.0f} evaluation(s) exported, {len(rows)} evaluator row(s) in metrics.csv")


METRIC = re.compile(r"\b(silo_[a-z0-9_]+)\b")


def check_grafana(stack: Stack, note: list[str]) -> None:
    dash = json.loads((ROOT / "deploy/grafana/dashboards/silo.json").read_text())
    exprs = [t["expr"] for p in dash["panels"] for t in p.get("targets", [])]
    names = set(stack.prom_get("/api/v1/label/__name__/values")["data"])
    missing = sorted({m for e in exprs for m in METRIC.findall(e)} - names)
    check(not missing, f"the dashboard queries metrics the stack never exported: {missing}")
    for e in exprs:
        stack.prom_query(e)  # every query parses and evaluates
    check(any("silo_eval_" in e for e in exprs), "the dashboard has no evaluation panel")
    note.append(
        f"{len(exprs)} queries, {len({m for e in exprs for m in METRIC.findall(e)})} metric names, all exported"
    )


def check_finish(stack: Stack, note: list[str]) -> None:
    target = int(_learner_env_steps(stack)) + 300
    env = {"SILO_STEPS": str(target)}
    stack.up(env=env)
    cid = stack.ids("learner")[0]
    wait_for(
        f"the run to finish at {target} env steps", lambda: stack.inspect(cid, "{{.State.Status}}") == "exited", 1200, 5
    )
    check(stack.inspect(cid, "{{.State.ExitCode}}") == "0", "the learner did not exit 0 at the end of the run")
    finals = [r for r in _metrics_rows(stack) if r.get("source") == "final"]
    check(len(finals) == 1, f"expected one final row, found {len(finals)}")
    check(bool(stack.read_run_file("final_eval.json")), "no final_eval.json")
    note.append(f"finished at {target} env steps, one final row")
    n_resumes = len(_resumes(stack))
    stack.up(env=env)
    wait_for(
        "the learner to exit on the finished run", lambda: stack.inspect(cid, "{{.State.Status}}") == "exited", 600, 3
    )
    check(stack.inspect(cid, "{{.State.ExitCode}}") == "0", "the learner did not exit 0 on a finished run")
    finals = [r for r in _metrics_rows(stack) if r.get("source") == "final"]
    check(len(finals) == 1, f"`up` on a finished run added a final row: {len(finals)} now")
    check(len(_resumes(stack)) == n_resumes, "`up` on a finished run resumed it")
    note.append("`up` again: learner exits 0 at once, still one final row")


def check_down(stack: Stack, note: list[str]) -> None:
    stack.compose("down", "-v", "--remove-orphans")
    label = f"label=com.docker.compose.project={PROJECT}"
    left = {
        kind: run(["docker", kind, "ls", "-q", "--filter", label] + (["-a"] if kind == "container" else [])).split()
        for kind in ("container", "volume", "network")
    }
    check(not any(left.values()), f"down -v left {left}")
    note.append("no container, volume or network left")


# -- setup -----------------------------------------------------------------------------------------
def demos() -> Path:
    """Small train / test demonstration files (generated once, then cached)."""
    data = CACHE / "data"
    data.mkdir(parents=True, exist_ok=True)
    for split, num in (("train", 3), ("test", 2)):
        path = data / f"{TASK}-{split}.h5"
        if not path.exists():
            run(
                [
                    sys.executable,
                    "-m",
                    "silo",
                    "demos",
                    "generate",
                    "--task",
                    TASK,
                    "--split",
                    split,
                    "--num",
                    str(num),
                    "--out",
                    str(path),
                    "--quiet",
                ]
            )
    return data


def torch_wheel(given: str | None) -> Path | None:
    """The CPU torch wheel to build with: --torch-wheel, $SILO_TORCH_WHEEL, else one in pip's find-links."""
    if given:
        return Path(given)
    found = sorted(glob.glob("/opt/wheels/torch-2.13.0+cpu-cp311-*.whl"))
    return Path(found[-1]) if found else None


def build_context_extras(wheel: Path | None) -> dict[str, str]:
    """Put the wheel and the host's CA bundle where deploy/Dockerfile picks them up; the build args."""
    args: dict[str, str] = {}
    if wheel is not None:
        dest = ROOT / "deploy" / "wheels" / wheel.name
        if not dest.exists():
            try:
                os.link(wheel, dest)
            except OSError:
                shutil.copy2(wheel, dest)
        args["SILO_TORCH_SPEC"] = f"/wheels/{wheel.name}"
        args["SILO_TORCH_INDEX_URL"] = os.environ.get("SILO_PIP_INDEX_URL", "https://pypi.org/simple")  # torch's deps
    for var in ("PIP_CERT", "REQUESTS_CA_BUNDLE", "SSL_CERT_FILE"):
        bundle = os.environ.get(var)
        if bundle and Path(bundle).is_file():
            dest = ROOT / "deploy" / "certs" / "host-ca-bundle.crt"
            if not dest.exists() or dest.read_bytes() != Path(bundle).read_bytes():
                shutil.copyfile(bundle, dest)
            break
    return args


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--keep", action="store_true", help="leave the stack up after a failure (default: down -v)")
    p.add_argument("--torch-wheel", default=os.environ.get("SILO_TORCH_WHEEL"), help="CPU torch wheel to build with")
    p.add_argument("--train-args", default=TRAIN_ARGS, help=f"SILO_TRAIN_ARGS of the run (default: {TRAIN_ARGS})")
    args = p.parse_args(argv)
    compose = shutil.which("docker-compose")
    if compose is None or shutil.which("docker") is None:
        print("compose-test: docker-compose and the docker CLI are needed (make system-deps)", file=sys.stderr)
        return 1
    summary = Summary()
    stack: Stack | None = None
    failed = True
    with docker_engine() as engine:
        try:
            with summary.step("engine") as note:
                note.append(engine)
            with summary.step("stand-in images (debootstrap + Debian packages)") as note:
                images = ensure_standins()
                note.append(f"{images.python}, {images.redis}, {images.prometheus}")
            with summary.step("demonstrations") as note:
                data = demos()
                note.append(str(data))
            env = {
                **os.environ,
                "COMPOSE_PROJECT_NAME": PROJECT,
                "SILO_REDIS_PASSWORD": secrets.token_hex(16),
                "SILO_GRPC_TOKEN": secrets.token_hex(16),
                "RAY_AUTH_TOKEN": secrets.token_hex(32),
                "GRAFANA_ADMIN_PASSWORD": secrets.token_hex(12),
                "SILO_IMAGE": IMAGE,
                "SILO_BASE_IMAGE": images.python,
                "SILO_REDIS_IMAGE": images.redis,
                "SILO_PROMETHEUS_IMAGE": images.prometheus,
                "SILO_BUILD_NETWORK": "host",
                "SILO_DATA": str(data),
                "SILO_ACTORS": str(ACTORS),
                "SILO_STEPS": str(STEPS_UNREACHED),
                "SILO_TRAIN_ARGS": args.train_args,
                "SILO_RAY_DASHBOARD_PORT": str(free_port()),
                "SILO_PROMETHEUS_PORT": str(free_port()),
                "SILO_GRAFANA_PORT": str(free_port()),
                **build_context_extras(torch_wheel(args.torch_wheel)),
            }
            stack = Stack(env, compose)
            stack.compose("down", "-v", "--remove-orphans")  # what an interrupted earlier run left
            with summary.step("docker-compose build") as note:
                stack.compose("build", timeout_s=3600)
                check_image(note)
            with summary.step("docker-compose up -d --scale actors=2") as note:
                t = time.monotonic()
                stack.up()
                note.append(f"up returned in {time.monotonic() - t:.1f} s")
            with summary.step("first env step (Redis replay stats)") as note:
                wait_for("the first episode in Redis", lambda: stack.stored(), 900, 2)
            with summary.step("training: env steps grow in Prometheus, every SILO target up") as note:
                check_training(stack, note)
            with summary.step("ray job submit: with RAY_AUTH_TOKEN, without") as note:
                check_ray_job(stack, note)
            with summary.step("gRPC weight service: token required") as note:
                check_grpc(stack, note)
            with summary.step("Redis: password required") as note:
                check_redis_auth(stack, note)
            with summary.step("docker kill of an actor container") as note:
                check_kill_actor(stack, note)
            with summary.step("docker kill of the learner container") as note:
                check_kill_learner(stack, note)
            with summary.step("learner crash (SIGKILL of the driver)") as note:
                check_learner_crash(stack, note)
            with summary.step("docker-compose stop + up") as note:
                check_stop_up(stack, note)
            with summary.step("periodic evaluation") as note:
                check_evaluation(stack, note)
            with summary.step("Grafana dashboard queries vs exported metrics") as note:
                check_grafana(stack, note)
            with summary.step("finished run: up leaves it alone") as note:
                check_finish(stack, note)
            with summary.step("docker-compose down -v") as note:
                check_down(stack, note)
            failed = False
        except CheckFailed as exc:
            print(f"\ncompose-test FAILED: {exc}", file=sys.stderr)
        finally:
            if failed and stack is not None:
                try:
                    print(stack.compose("logs", "--tail", "40", timeout_s=120)[-12000:], file=sys.stderr)
                except Exception as exc:
                    print(f"(could not read the logs: {exc})", file=sys.stderr)
                if not args.keep:
                    try:
                        stack.compose("down", "-v", "--remove-orphans", timeout_s=300)
                    except Exception as exc:
                        print(f"(down -v failed: {exc})", file=sys.stderr)
            summary.print()
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
