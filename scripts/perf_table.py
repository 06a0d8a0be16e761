"""Write docs/performance.md from the benchmarks' result files in bench/results/.

    python scripts/perf_table.py [--check]

`make bench` runs every script in bench/ and each writes `bench/results/<name>.json`; this turns
those files into one table (figure, baseline measured in the same run, ratio, target) and adds
the earlier measurements kept in `bench/results/conditions.json`. That file also says on which
host and under what load each current result file was measured, keyed by the file's digest: a
result file re-made by `make bench` shows "conditions not recorded" until its entry is updated.
`--check` exits 1 when docs/performance.md is not what the files give (`make docs` rewrites it).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

OUT = Path("docs/performance.md")
Row = tuple[str, str, str, str, str]
"""(benchmark, figure, baseline in the same run, ratio, target)."""


def env_speed(d: dict[str, Any]) -> list[Row]:
    lift = d["envs"]["robosuite Lift (Sawyer)"]
    raw = d["envs"].get("raw mj_step (Obstacle push model)")
    rows = []
    for name, label in (("ObstaclePushEnv", "Obstacle push"), ("PickAndPlaceEnv", "Pick-and-place")):
        e = d["envs"][name]
        met = "met" if e["step_ratio_vs_lift"] >= d["target_step_ratio"] else "**not met**"
        base = f"robosuite Lift + Sawyer {lift['steps_per_s']} steps/s, reset {lift['reset_ms']} ms"
        ratio = f"{e['step_ratio_vs_lift']} (steps), {e['reset_ratio_vs_lift']} (reset time)"
        stock = d["envs"].get(f"{name} (robosuite step)")
        if stock is not None and raw is not None:
            base += (
                f"; the same task stepped by robosuite's `step` {stock['steps_per_s']} steps/s; "
                f"raw `mj_step` on its model {raw['steps_per_s']} steps/s"
            )
            ratio += (
                f"; {e['speedup_vs_stock']} x robosuite's `step`; {e['step_ratio_vs_raw_mj_step']} of raw "
                f"`mj_step` (robosuite's `step`: {stock['step_ratio_vs_raw_mj_step']})"
            )
        rows.append(
            (
                f"task env speed, {label} (CPU time)",
                f"{e['steps_per_s']} steps/s, reset {e['reset_ms']} ms",
                base,
                ratio,
                f">= {d['target_step_ratio']} ({met})",
            )
        )
    return rows


def learner_speed(d: dict[str, Any]) -> list[Row]:
    target = d["target_ratio"]
    two = d["ratio_two_processes_over_best_bare"]
    per_round = d["ratio_two_processes_over_best_bare_per_round"]
    return [
        (
            "learner update, one process (sample + HER + SAC + meta double DQN)",
            f"{d['real_updates_per_s']} real updates/s; `--learner-threads 2` "
            f"{d['real_learner_threads_2_updates_per_s']}/s",
            f"bare SAC on random tensors {d['bare_sac_updates_per_s']}/s "
            f"({d['bare_sac_torch_threads_2_updates_per_s']}/s on 2 torch threads); "
            f"bare SAC + meta {d['bare_sac_plus_meta_updates_per_s']}/s",
            f"{d['ratio_real_over_bare']} ({d['ratio_real_over_bare_sac_plus_meta']} against bare SAC + meta); "
            f"threads 2: {d['ratio_real_learner_threads_2_over_bare']}",
            f">= {target} (**not met**)" if d["ratio_real_over_bare"] < target else f">= {target} (met)",
        ),
        (
            "learner update, meta steps in a second process (`--learner-processes 2`)",
            f"{d['real_learner_processes_2_per_rollout_updates_per_s']} updates/s per rollout of 50 (`silo train`), "
            f"{d['real_learner_processes_2_per_chunk_10_updates_per_s']}/s per chunk of 10 (distributed learner), "
            f"{d['real_learner_processes_2_per_step_updates_per_s']}/s with one round trip per step",
            "the faster bare SAC (1 or 2 torch threads)",
            f"{two} (per round {min(per_round)}-{max(per_round)}, median of {d['rounds']} rounds); "
            f"per chunk of 10 {d['ratio_real_learner_processes_2_per_chunk_10_over_bare']}",
            f">= {target} ({'met' if two >= target else '**not met**'})",
        ),
        (
            "learner update, the FLOP ceiling of one process (torch `FlopCounterMode`)",
            f"one meta double-DQN step {d['meta_step_mflop']} MFLOP of matmul",
            f"one SAC step {d['sac_step_mflop']} MFLOP",
            f"ceiling {d['matmul_flop_ceiling_ratio']}; the real update reaches {d['ratio_real_over_ceiling']} of it",
            "-",
        ),
        (
            "learner update, sampling + HER cost",
            f"sampled SAC {d['sampled_sac_updates_per_s']}/s",
            f"bare SAC {d['bare_sac_updates_per_s']}/s",
            str(d["ratio_sampled_sac_over_bare"]),
            "-",
        ),
    ]


def train_speed(d: dict[str, Any]) -> list[Row]:
    rounds = ", ".join(f"{b / a:.2f}" for a, b in d["per_round"])
    same = "the same final weights each round" if all(d["same_weights_each_round"]) else "weights differ"
    return [
        (
            f"local training, `--learner-processes 2` ({d['steps']:,} env steps of {d['task']}, {d['rounds']} rounds)",
            f"{d['env_steps_per_s_learner_processes_2']} env steps/s",
            f"one process {d['env_steps_per_s_learner_processes_1']} env steps/s",
            f"{d['ratio_two_over_one']} (per round {rounds}); {same}",
            "-",
        )
    ]


def adam_fused(d: dict[str, Any]) -> list[Row]:
    nets = ("critic", "actor", "meta")
    return [
        (
            "Adam step, fused vs default (critic / actor / meta Q)",
            " / ".join(f"{d[f'{n}_fused_ms']} ms" for n in nets),
            "default " + " / ".join(f"{d[f'{n}_default_ms']}" for n in nets) + " ms",
            " / ".join(f"{d[f'{n}_speedup']}x" for n in nets),
            "-",
        )
    ]


def grpc_latency(d: dict[str, Any]) -> list[Row]:
    r = d["results"]
    kib = d["weights"]["safetensors_bytes"] / 1024
    return [
        (
            f"gRPC weight fetch ({kib:.0f} KiB safetensors; {d['transport']})",
            f"`get()` p50 {r['weights_get']['p50_ms']:.2f} ms, p99 {r['weights_get']['p99_ms']:.2f} ms",
            f"empty unary GetStatus p50 {r['status']['p50_ms']:.2f} ms, p99 {r['status']['p99_ms']:.2f} ms",
            f"+{d['weights_get_minus_status_p50_ms']:.2f} ms at p50",
            "-",
        )
    ]


def replay_insert(d: dict[str, Any]) -> list[Row]:
    rows = []
    for mode in ("always", "everysec"):
        m = d["modes"][mode]
        ours = m["ours"][0]
        if mode == "always":  # one synchronous client: the fair baseline is redis-benchmark's one client
            ref = m["redis_benchmark_c1_P1"]
            base = f"`redis-benchmark` SET, 1 client, same size: {ref['sets_per_s']:,.0f}/s"
            ratio = f"{ours['episodes_per_s'] / ref['sets_per_s']:.2f}"
        else:  # the fsync no longer bounds it: compare with redis-benchmark's pipelined ceiling
            ref = m["redis_benchmark_P16"]
            base = f"`redis-benchmark -P 16 -c 50` SET: {ref['sets_per_s']:,.0f}/s ({ref['MB_per_s']} MB/s)"
            ratio = "-"
        rows.append(
            (
                f"replay insert, `appendfsync {mode}`, 1 writer ({d['episode']['steps']}-step episodes)",
                f"{ours['transitions_per_s']:,.0f} transitions/s, {ours['MB_per_s']} MB/s "
                f"({ours['episodes_per_s']} episodes/s)",
                base,
                ratio,
                "-",
            )
        )
    return rows


def distributed_speed(d: dict[str, Any]) -> list[Row]:
    a = d["actor_vs_bare_env"]
    split = a["actor_time_split"]
    ends = {e["actors"]: e["learner_env_steps_per_s"] for e in d["end_to_end"]}
    counts = sorted(ends)
    return [
        (
            "Ray rollout actor vs bare `env.step`",
            f"{a['actor_env_steps_per_s']} env steps/s in the actor ({split['env_step_reset']:.0%} env, "
            f"{split['policy_inference']:.0%} inference)",
            f"bare env.step {a['bare_env_steps_per_s']} steps/s",
            str(a["actor_vs_bare"]),
            f">= 0.9 ({'met' if a['actor_vs_bare'] >= 0.9 else '**not met**'})",
        ),
        (
            "distributed end to end, " + " / ".join(str(n) for n in counts) + " actors",
            " / ".join(f"{ends[n]}" for n in counts) + " env steps/s at the learner",
            "-",
            f"{ends[counts[-1]] / ends[counts[0]]:.2f} ({counts[-1]} vs {counts[0]})" if len(counts) > 1 else "-",
            "-",
        ),
    ]


def actor_memory(d: dict[str, Any]) -> list[Row]:
    m = d["per_actor_mean"]
    bare = d["bare_ray_actor"]
    return [
        (
            f"rollout actor memory ({d['task']}, after {d['episodes']} episodes; MB per actor)",
            f"RSS {m['rss_mb']['after_lean_true']}, PSS {m['pss_mb']['after_lean_true']}, "
            f"USS {m['uss_mb']['after_lean_true']} (`lean`, the default)",
            f"`lean=False`: RSS {m['rss_mb']['before_lean_false']}, PSS {m['pss_mb']['before_lean_false']}, "
            f"USS {m['uss_mb']['before_lean_false']}; a bare Ray actor RSS {bare['rss_mb']}",
            f"{m['rss_mb']['after_lean_true'] / m['rss_mb']['before_lean_false']:.2f} (RSS), "
            f"{m['uss_mb']['after_lean_true'] / m['uss_mb']['before_lean_false']:.2f} (USS)",
            "-",
        )
    ]


BENCHES: dict[str, Callable[[dict[str, Any]], list[Row]]] = {
    "env_speed": env_speed,
    "learner_speed": learner_speed,
    "train_speed": train_speed,
    "adam_fused": adam_fused,
    "grpc_latency": grpc_latency,
    "replay_insert": replay_insert,
    "distributed_speed": distributed_speed,
    "actor_memory": actor_memory,
}
"""Each benchmark in `make bench` order: the rows its `bench/results/<name>.json` gives."""


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:16]


def render(results: Path) -> str:
    conditions = json.loads((results / "conditions.json").read_text())
    out = [
        "# Performance",
        "",
        "Generated by `python scripts/perf_table.py` (`make docs`) from `bench/results/*.json`, which",
        "`make bench` re-makes (each script in `bench/` prints its figures and writes its file). The",
        "machines were shared with other work, so absolute figures are noisy: each benchmark reports a",
        "ratio against a baseline measured in the same run.",
        "",
        "| benchmark | command | figure | baseline (same run) | ratio | target | measured |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, rows_of in BENCHES.items():
        path = results / f"{name}.json"
        if not path.is_file():
            out.append(f"| {name} | `python bench/{name}.py` | not measured | | | | |")
            continue
        cond = conditions["current"].get(name)
        when = (
            f"{cond['date']}, {cond['conditions']}"
            if cond and cond["sha256_16"] == digest(path)
            else "conditions not recorded"
        )
        for i, row in enumerate(rows_of(json.loads(path.read_text()))):
            command = f"`python bench/{name}.py`" if i == 0 else "same"
            out.append(f"| {row[0]} | {command} | " + " | ".join(row[1:]) + f" | {when if i == 0 else 'same'} |")
    out += [
        "",
        "## Earlier measurements",
        "",
        "Kept from `bench/results/conditions.json` (`earlier`): the same benchmarks on other hosts and code.",
        "",
        "| benchmark | date | conditions | figure | baseline | ratio |",
        "|---|---|---|---|---|---|",
    ]
    for e in conditions["earlier"]:
        out.append(
            f"| {e['bench']} | {e['date']} | {e['conditions']} | {e['figure']} | {e['baseline']} | {e['ratio']} |"
        )
    actor = results / "actor_memory.json"
    if actor.is_file():
        out += ["", "## What a rollout actor's memory is made of", ""] + actor_memory_notes(
            json.loads(actor.read_text())
        )
    learner = results / "learner_speed.json"
    if learner.is_file():
        out += ["", "## Why the learner ratio needs a second process", ""] + notes(json.loads(learner.read_text()))
    return "\n".join(out) + "\n"


def actor_memory_notes(d: dict[str, Any]) -> list[str]:
    """The parts of an actor's RSS (`bench/actor_memory.py`'s probe, one Ray worker) and what `lean` cuts."""
    bare = d["bare_ray_actor"]
    m = d["per_actor_mean"]
    out = [
        f"RSS added by each part, built one after another in one Ray worker (a bare Ray actor holds RSS "
        f"{bare['rss_mb']} MB, USS {bare['uss_mb']} MB):",
        "",
        "| part | RSS added (MB) | RSS (MB) |",
        "|---|---|---|",
    ]
    out += [f"| {p['part']} | {p['rss_added_mb']:+.1f} | {p['rss_mb']} |" for p in d["parts_in_a_ray_worker"]]
    out += [
        "",
        f"`RolloutWorker(lean=True)` (the default) against `lean=False`, {d['actors_per_group']} actors each, after "
        f"{d['episodes']} episodes: RSS {m['rss_mb']['before_lean_false']} -> {m['rss_mb']['after_lean_true']} MB, "
        f"PSS {m['pss_mb']['before_lean_false']} -> {m['pss_mb']['after_lean_true']} MB, "
        f"USS {m['uss_mb']['before_lean_false']} -> {m['uss_mb']['after_lean_true']} MB per actor. `lean` builds the",
        "agent without the learner's replay capacity, empties MuJoCo's asset cache (decoded meshes) and trims the",
        "C heap after the env is built and after the first episode, and starts the actor with `MALLOC_ARENA_MAX=2`",
        "(`services/actor.py`). What stays is mostly the env (the compiled MuJoCo model of the Sawyer scene, a",
        "90 MB model buffer of meshes, and its MjData, whose arena robosuite's `njmax`/`nconmax` of 5000 size to",
        "1.25 GB of address space, partly touched), torch's and robosuite's libraries (their file pages are",
        "shared between actors: see PSS) and Ray's worker.",
    ]
    return out


def notes(d: dict[str, Any]) -> list[str]:
    """What the learner benchmark's figures say, with the figures of its result file."""
    sac, meta = d["sac_step_mflop"], d["meta_step_mflop"]
    return [
        f"- One meta double-DQN step does {meta} MFLOP of matrix multiplies (the online net's values for",
        f"  every candidate of each next window, for the double-DQN argmax), one SAC step {sac}, so one thread",
        f"  can reach at most {sac} / {sac + meta:.1f} = {d['matmul_flop_ceiling_ratio']} of bare SAC's rate. "
        "The paper's schedule runs",
        "  as many meta updates as SAC updates and the two networks share nothing, so `silo.meta_worker` runs",
        "  the meta steps in a child process on a second core (safetensors frames over a pipe; the same",
        "  numbers bit for bit, `tests/test_meta_worker.py`). A thread (`--learner-threads 2`) gains little:",
        "  each step is hundreds of small torch calls and the Python between them holds the GIL.",
        "- A round trip per gradient step costs about a third "
        f"({d['ratio_real_learner_processes_2_per_step_over_bare']}), so the distributed learner",
        "  takes its steps in chunks of 10 (`update_chunk`). A whole local run gains less than the update",
        "  does (`train_speed`), because rollouts and updates alternate and the rollouts use one core; in",
        "  distributed training on 2 cores the actors already use the second core (earlier measurements).",
        "  Give the learner a machine with a core to spare.",
        "- Fused Adam (`adam_fused`), Polyak averaging in one `_foreach_lerp_`, the window forward with its",
        "  first layer split by input block and in-place ReLUs make every update cheaper; they leave the",
        "  one-process ratio where it was, because the bare SAC baseline got faster too.",
    ]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", default="bench/results", type=Path)
    parser.add_argument("--out", default=OUT, type=Path)
    parser.add_argument("--check", action="store_true", help="exit 1 if --out differs from what the files give")
    args = parser.parse_args()
    text = render(args.results)
    if args.check:
        if not args.out.is_file() or args.out.read_text() != text:
            print(f"{args.out} is out of date: run python scripts/perf_table.py", file=sys.stderr)
            return 1
        return 0
    args.out.write_text(text)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
