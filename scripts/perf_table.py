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


def _sparse_meta(d: dict[str, Any]) -> list[Row]:
    """The `--meta-update-every` row, where the result file has it."""
    key = next((k for k in d if k.startswith("ratio_meta_update_every_")), None)
    if key is None:
        return []
    every = key.removeprefix("ratio_meta_update_every_").removesuffix("_over_real")
    return [
        (
            f"learner update, meta step on every {every}th gradient step (`--meta-update-every {every}`)",
            f"{d[f'real_meta_update_every_{every}_updates_per_s']} updates/s",
            f"the real update (a meta step on every one) {d['real_updates_per_s']}/s",
            f"{d[key]}",
            "-",
        )
    ]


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
        *_sparse_meta(d),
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


def scaling_model(d: dict[str, Any]) -> list[Row]:
    by_n = {p["actors"]: p for p in d["predictions"]}
    figure = "; ".join(
        f"{n} actors {by_n[n]['env_steps_per_s']:.0f} env steps/s ({by_n[n]['bottleneck']})" for n in (8, 32, 128)
    )
    checks = d["check"]
    base = (
        "; ".join(f"{c['actors']} actor(s) {c['measured_env_steps_per_s']:.1f} env steps/s" for c in checks)
        + " measured here"
        if checks
        else "no check runs"
    )
    ratio = (
        ", ".join(f"{c['used_measured_over_predicted']:.2f}" for c in checks)
        + " (measured / predicted with the cores each run got)"
        if checks
        else "-"
    )
    return [(f"scaling model ({d['task']}, one learner, N actors; predicted)", figure, base, ratio, "-")]


BENCHES: dict[str, Callable[[dict[str, Any]], list[Row]]] = {
    "env_speed": env_speed,
    "learner_speed": learner_speed,
    "train_speed": train_speed,
    "adam_fused": adam_fused,
    "grpc_latency": grpc_latency,
    "replay_insert": replay_insert,
    "distributed_speed": distributed_speed,
    "actor_memory": actor_memory,
    "scaling_model": scaling_model,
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
    scaling = results / "scaling_model.json"
    if scaling.is_file():
        out += ["", "## Scaling beyond this machine", ""] + scaling_notes(json.loads(scaling.read_text()))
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


def _ms(x: float) -> str:
    return f"{x * 1e3:.2f}"


def scaling_notes(d: dict[str, Any]) -> list[str]:
    """`bench/scaling_model.py`: the measured parts, the predicted rates and the check on this machine."""
    m, p, t = d["measured"], d["parts"], d["success_target"]
    a, lrn, rb, ri, w = m["actor"], m["learner"], m["redis_bytes_per_episode"], m["redis_insert"], m["weights"]
    rr = d["replay_ratio"]
    load = d["machine"]
    out = [
        "`python bench/scaling_model.py` measures the parts of the distributed runner in CPU seconds on this",
        f"host ({load['cpus']} cores; load average {load['load_average_start']} at the start, "
        f"{load['load_average_end']} at the end,",
        f"the benchmark at niceness {load['niceness']}) and predicts env steps/s for N actors and one learner as the",
        "smallest of the limits below.",
        "",
        "| part | measured |",
        "|---|---|",
        f"| actor, per env step (RolloutWorker: Algorithm 1, insert, a weight fetch per episode) | "
        f"{_ms(a['cpu_s_per_step'])} ms CPU: env {_ms(a['env_cpu_s_per_step'])}, policy inference "
        f"{_ms(a['policy_cpu_s_per_step'])}, the rest {_ms(a['rest_cpu_s_per_step'])} |",
        f"| learner, per gradient step (sample + HER + SAC + meta double DQN, chunks of {lrn['update_chunk']}) | "
        f"{_ms(lrn['cpu_s_per_update'])} ms CPU |",
        "| learner, per consumed episode (mirror, publish, one fetch served) | "
        f"{_ms(lrn['cpu_s_per_episode'])} ms CPU: "
        f"mirror {_ms(lrn['mirror_cpu_s_per_episode'])}, publish {_ms(lrn['publish_cpu_s'])}, fetch "
        f"{_ms(lrn['weight_fetch_cpu_s_both_sides'])} |",
        f"| replay ratio | {rr['updates_per_episode']} gradient steps per {rr['steps_per_episode']:.0f}-step episode = "
        f"{rr['updates_per_env_step']:.3g} per env step (the longest recorded w=7 run: "
        f"{rr['recorded_run_updates_per_env_step']}) |",
        f"| Redis, per episode | {rb['encoded_fields']:.0f} B encoded fields, `used_memory` "
        f"+{rb['used_memory_growth']:.0f} B, AOF +{rb['aof_growth']:.0f} B; "
        f"redis-server CPU {_ms(ri['cpu_s_per_insert'])} ms per insert, {_ms(ri['cpu_s_per_mirrored_episode'])} ms "
        "per mirrored episode |",
        f"| Redis inserts, `appendfsync always` | {ri['one_client_episodes_per_s']:.0f} episodes/s (1 client), "
        f"{ri['clients_episodes_per_s']:.0f}/s ({ri['clients']} clients in threads) |",
        f"| weight fetch | {w['grpc_message_bytes']} B message ({w['safetensors_bytes']} B safetensors, "
        f"{w['tensors']} tensors); {_ms(lrn['weight_fetch_wall_s_loopback'])} ms over loopback |",
        "",
        "Limits (env steps/s): actors N / actor CPU per step; learner 1 / (updates per step x update CPU + "
        "episode CPU / steps per episode) = "
        f"{1 / p['learner_cpu_s_per_step']:.1f}; Redis steps per episode x the lower of 1 / its CPU per episode "
        f"and its measured insert rate; network {p['link_bytes_per_s'] * 8 / 1e9:.0f} Gbit/s / "
        f"{p['link_bytes_per_step']:.0f} B per env step (a weight fetch per episode, each episode sent twice). "
        "Assumed: " + "; ".join(d["assumptions"]) + ".",
        "",
        f"| actors | env steps/s | bottleneck | hours to {t['success']:.2f} on {d['task']} | "
        "if the learner kept up: env steps/s (bottleneck) |",
        "|---|---|---|---|---|",
    ]
    for row in d["predictions"]:
        alone = row["if_the_learner_kept_up"]
        out.append(
            f"| {row['actors']} | {row['env_steps_per_s']:.1f} | {row['bottleneck']} | {row['hours_to_target']:.1f} | "
            f"{alone['env_steps_per_s']:.0f} ({alone['bottleneck']}) |"
        )
    sat = d["saturation"]

    def actors(n: int) -> str:
        return f"{n:,} actor" + ("" if n == 1 else "s")

    def reach(part: str) -> str:
        return f"{sat[part]['env_steps_per_s']:,.0f} env steps/s, reached by {actors(sat[part]['actors_to_reach'])}"

    out += [
        "| GPU learner | not measured | | | |",
        "",
        f"Hours: {t['env_steps']:,} env steps (the median over the recorded {', '.join(t['from'])} runs",
        f"of the env steps at which each first reached {t['success']:.2f} success; a warm-started run counts the run",
        f"it started from; not reached: {', '.join(t['not_reached']) or 'none'}) over the rate predicted",
        f"at the recorded runs' {rr['recorded_run_updates_per_env_step']} gradient steps per env step (episodes end",
        "early once the policy succeeds, so a run's gradient steps per env step exceed one fresh episode's).",
        "",
        f"Where each part saturates (own cores): the learner at {reach('learner')}; Redis at {reach('redis')};",
        f"the network at {reach('network')}. So one learner is the bottleneck from "
        f"{actors(d['crossovers']['learner'])} on:",
        "more actors add nothing until the learner is faster (a GPU, `--learner-processes 2`, a faster core) or",
        f"split; Redis becomes the bottleneck next, from {actors(d['crossovers_if_the_learner_kept_up']['redis'])} if "
        f"the learner kept up. GPU learner: {d['gpu_learner']}.",
        "",
        "Check on this machine: `services.train.run_distributed` (local Ray, redis-server, learner process) for "
        f"{'/'.join(str(n) for n in sorted({c['run']['learner_env_steps'] for c in d['check']}))}",
        "env steps each, measured from the learner's first episode to the end of training (`learner_summary.json`),",
        "predicted with C = min(N + 1, cores) cores shared by the actors, the learner and Redis, where cores is:",
        "this machine's count; what two nice-19 spinning processes got right before the run (the host ran other",
        "work); what the run's process tree (Ray, Redis, learner, actors) got per wall second over the whole run",
        "(start-up and final evaluation included):",
        "",
        "| actors | measured env steps/s | machine cores: predicted (bottleneck), measured / predicted | "
        "probe cores: predicted, ratio | cores the run got: predicted, ratio |",
        "|---|---|---|---|---|",
    ]
    for c in d["check"]:
        out.append(
            f"| {c['actors']} | {c['measured_env_steps_per_s']:.1f} | {c['machine_cores']}: "
            f"{c['machine_predicted_env_steps_per_s']:.1f} ({c['machine_bottleneck']}), "
            f"{c['machine_measured_over_predicted']:.2f} | {c['probe_cores']}: "
            f"{c['probe_predicted_env_steps_per_s']:.1f}, {c['probe_measured_over_predicted']:.2f} | "
            f"{c['used_cores']:.2f}: {c['used_predicted_env_steps_per_s']:.1f}, "
            f"{c['used_measured_over_predicted']:.2f} |"
        )
    for f in d.get("check_failed", []):
        timed_out = all("timed out during startup" in e for e in f["errors"])
        why = "Ray's node start, which gives up after 30 s, timed out" if timed_out else f["errors"][-1]
        probe = f" | {f['available_cores_before']} cores before it |" if "available_cores_before" in f else " | |"
        out.append(f"| {f['actors']} | did not start ({len(f['errors'])} tries): {why} |{probe} |")
    out += [
        "",
        "The recorded distributed runs that were not resumed (one learner process's whole run, an evaluator",
        "beside it; other hosts and earlier code), predicted at each run's gradient steps per env step on its",
        "host's cores:",
        "",
        "| run | host | env steps/s | gradient steps per env step | predicted (bottleneck) | measured / predicted |",
        "|---|---|---|---|---|---|",
    ]
    for r in d["recorded_runs_check"]:
        out.append(
            f"| {r['run']} | {r['machine']} | {r['env_steps_per_s']:.1f} | {r['updates_per_env_step']:.3f} | "
            f"{r['predicted_env_steps_per_s']:.1f} ({r['predicted_bottleneck']}) | {r['measured_over_predicted']:.2f} |"
        )
    here = [c["used_measured_over_predicted"] for c in d["check"]]
    there = [r["measured_over_predicted"] for r in d["recorded_runs_check"]]
    if here and there:
        out += [
            "",
            f"Measured / predicted: {min(here):.2f}-{max(here):.2f} for the runs here (with the cores each got; Ray's",
            "and the learner's start-up are in those cores but not in the learner's rate), "
            f"{min(there):.2f}-{max(there):.2f} for the",
            "recorded runs: the CPU seconds per part were measured on a host whose cores were shared with other",
            "work, which makes each part cost more than on the recorded runs' hosts, so the predictions above",
            "are conservative for an unloaded core by about that factor (a factor common to every CPU part",
            "leaves the bottlenecks where they are).",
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
