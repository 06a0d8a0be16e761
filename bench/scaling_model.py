"""Scaling model of the distributed runner: env steps/s with N actors and one learner, from measured parts.

Measures the parts on this machine in CPU seconds (bench/scaling/measure.py) and checks the model
against end-to-end distributed runs with 1, 2 and 4 actors here (bench/scaling/check_runs.py),
then predicts the env steps/s and the bottleneck for N = 1 ... 128 actors
(bench/scaling/model.py), and the hours to 0.80 success on Obstacle push from the recorded runs
(bench/scaling/recorded.py); bench/scaling/result.py puts the result file together.

    python bench/scaling_model.py [--episodes 20] [--check-steps 1500] [--check-actors 1 2 4]

Writes bench/results/scaling_model.json and prints the tables. `--remodel JSON` models a result
file's measured figures again without measuring; `--add-checks JSON` runs only the check runs
and merges them into it.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench.scaling.check_runs import check_config, check_runs  # noqa: E402
from bench.scaling.measure import RAW_KEYS, measure  # noqa: E402
from bench.scaling.result import result_of  # noqa: E402


def print_tables(res: dict[str, Any]) -> None:
    p = res["parts"]
    print(
        f"actor  {p['actor_cpu_s_per_step'] * 1e3:.2f} ms CPU/env step; learner "
        f"{p['learner_cpu_s_per_update'] * 1e3:.2f} ms CPU/update, "
        f"{p['learner_cpu_s_per_episode'] * 1e3:.1f} ms CPU/episode; redis "
        f"{p['redis_cpu_s_per_episode'] * 1e3:.2f} ms CPU/episode, {p['redis_episodes_per_s']:.0f} episodes/s; "
        f"weights {p['weight_fetch_bytes']:.0f} B/fetch, episode {p['episode_bytes']:.0f} B"
    )
    t = res["success_target"]
    print(f"\n{'actors':>6} {'env steps/s':>12} {'bottleneck':>12} {'h to ' + str(t['success']):>8}")
    for row in res["predictions"]:
        alone = row["if_the_learner_kept_up"]
        print(
            f"{row['actors']:>6} {row['env_steps_per_s']:>12.1f} {row['bottleneck']:>12} "
            f"{row['hours_to_target']:>8.2f}   (learner kept up: {alone['env_steps_per_s']:.0f}, {alone['bottleneck']})"
        )
    print(f"gpu learner: {res['gpu_learner']}")
    for c in res["check"]:
        print(
            f"check {c['actors']} actor(s): measured {c['measured_env_steps_per_s']:.1f} env steps/s; predicted "
            + "; ".join(
                f"{k} {c[k + '_cores']} cores {c[k + '_predicted_env_steps_per_s']:.1f} ({c[k + '_bottleneck']}): "
                f"{c[k + '_measured_over_predicted']:.2f}"
                for k in ("machine", "probe", "used")
            )
        )


def rounded(x: Any) -> Any:
    if isinstance(x, float):
        return float(f"{x:.4g}")
    if isinstance(x, dict):
        return {k: rounded(v) for k, v in x.items()}
    if isinstance(x, list):
        return [rounded(v) for v in x]
    return x


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=20, help="actor episodes timed")
    p.add_argument("--clients", type=int, default=8, help="concurrent writers of the Redis insert rate")
    p.add_argument("--copies", type=int, default=400, help="episodes inserted per insert-rate figure")
    p.add_argument("--check-steps", type=int, default=1500, help="env steps of each check run")
    p.add_argument("--check-actors", type=int, nargs="*", default=[1, 2, 4])
    p.add_argument("--out", default=str(ROOT / "bench" / "results"))
    p.add_argument(
        "--add-checks", metavar="JSON", help="no measuring of parts: run the --check-actors runs, merge them into JSON"
    )
    p.add_argument("--remodel", metavar="JSON", help="no measuring: model the measured figures of this result file")
    args = p.parse_args()
    if args.add_checks:
        raw = json.loads(Path(args.add_checks).read_text())
        tmp = Path(tempfile.mkdtemp(prefix="silo-scaling-"))
        try:
            runs = check_runs(check_config(raw, tmp), tmp, args.check_actors)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        again = {r["actors"] for r in runs}
        raw["check_runs"] = sorted(
            [r for r in raw["check_runs"] if r["actors"] not in again] + runs, key=lambda r: int(r["actors"])
        )
        raw["machine"]["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
        res = rounded(result_of({k: raw[k] for k in RAW_KEYS}))
    elif args.remodel:
        raw = json.loads(Path(args.remodel).read_text())
        if "check_runs" not in raw:  # a file written before the check runs were kept apart
            raw["check_runs"] = [c["run"] for c in raw.get("check", [])]
        raw = {k: raw[k] for k in RAW_KEYS}
        res = rounded(result_of(raw))
    else:
        tmp = Path(tempfile.mkdtemp(prefix="silo-scaling-"))
        try:
            res = rounded(result_of(measure(args, tmp)))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    print_tables(res)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "scaling_model.json").write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {out / 'scaling_model.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
