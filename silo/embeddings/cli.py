"""`silo embeddings ...`: make and train the 3D position predictor (paper App. B.4).

    silo embeddings collect --task T --frames N [--seed S] [--carry P] --out FILE.npz
    silo embeddings collect --task T --frames N [--seed S] --policy CKPT [CKPT ...] --demos FILE
        [--meta-epsilon E] --out FILE.npz
    silo embeddings train --data FILE.npz [FILE.npz ...] --epochs E [--seed S] [--batch-size B]
        [--lr-schedule constant|cosine] [--init DIR [--init-data FILE.npz ... | --init-frames-unknown]] --out DIR

`train` prints one line per epoch and the held-out error in mm, and writes DIR/model.safetensors,
DIR/predictor.json and DIR/metrics.json. Use DIR as `silo train --embedding position-predictor
--embedding-weights DIR`. Bad files raise ValueError/FileNotFoundError, which `silo.cli` prints
as ``error: ...`` with exit status 2.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

__all__ = ["add_embeddings_subparser", "cmd_collect", "cmd_train"]

TASKS = ("obstacle-push", "pick-and-place")


def add_embeddings_subparser(subparsers: Any) -> argparse.ArgumentParser:
    """Add `embeddings collect` and `embeddings train` to the `silo` command's subparsers."""
    emb: argparse.ArgumentParser = subparsers.add_parser(
        "embeddings", help="collect frames for and train the 3D position predictor"
    )
    sub = emb.add_subparsers(dest="embeddings_command", required=True)

    col = sub.add_parser("collect", help="render frames paired with the block's true xyz to a .npz")
    col.add_argument("--task", required=True, choices=TASKS)
    col.add_argument("--frames", type=int, required=True, help="number of frames")
    col.add_argument("--seed", type=int, default=0, help="generator seed (default: 0)")
    col.add_argument(
        "--carry",
        type=float,
        default=0.0,
        help="pick-and-place: fraction of rollouts that grasp the block and carry it, never placed (default: 0)",
    )
    col.add_argument(
        "--policy",
        nargs="+",
        default=None,
        help="render the exploring rollouts of these trained checkpoints (taking turns) over --demos "
        "instead of scripted motions: the frames a policy meets in the loop",
    )
    col.add_argument("--demos", default=None, help="with --policy: the demonstrations to follow (the train split)")
    col.add_argument(
        "--meta-epsilon",
        type=float,
        default=0.1,
        help="with --policy: the learned meta's exploration rate (default: 0.1)",
    )
    col.add_argument("--out", required=True, help=".npz file to write (atomically)")
    col.set_defaults(func=cmd_collect)

    tr = sub.add_parser("train", help="train the position predictor CNN on a frames file")
    tr.add_argument("--data", required=True, nargs="+", help=".npz file(s) made by `silo embeddings collect`")
    tr.add_argument("--epochs", type=int, required=True, help="passes over the training frames")
    tr.add_argument("--seed", type=int, default=0, help="seed of the split, init and shuffling (default: 0)")
    tr.add_argument("--batch-size", type=int, default=4, help="mini-batch size (default: 4, the paper's)")
    tr.add_argument("--lr", type=float, default=1e-3, help="Adam learning rate (default: 1e-3)")
    tr.add_argument("--holdout", type=float, default=0.2, help="fraction of rollouts held out (default: 0.2)")
    tr.add_argument(
        "--lr-schedule",
        choices=("constant", "cosine"),
        default="constant",
        help="constant lr, or cosine decay from --lr to 0 over this run's updates (default: constant)",
    )
    tr.add_argument(
        "--init",
        default=None,
        help="continue from a predictor folder trained on the same --data, --seed and --holdout "
        "(frames it left out are left out again; or on other frames: see --init-data)",
    )
    tr.add_argument(
        "--init-data",
        nargs="+",
        default=None,
        help="with --init: the frames it was trained on, when --data are new frames (none in common); "
        "its held-out frames are scored too",
    )
    tr.add_argument(
        "--init-frames-unknown",
        action="store_true",
        help="with --init: --data are new frames and the init's own frames are not at hand (a released "
        "predictor): train on without checking that none of --data was among them (recorded in metrics.json)",
    )
    tr.add_argument("--threads", type=int, default=0, help="torch threads (default: 0 = torch's choice)")
    tr.add_argument("--out", required=True, help="folder for the weights, predictor.json and metrics.json")
    tr.set_defaults(func=cmd_train)
    return emb


def cmd_collect(args: argparse.Namespace) -> int:
    from silo.embeddings.dataset import collect

    start = time.perf_counter()
    shown = [0]

    def progress(done: int, total: int) -> None:
        if done // 100 > shown[0] // 100 or done == total:
            print(f"[{done}/{total}] {done / (time.perf_counter() - start):.1f} frames/s", flush=True)
        shown[0] = done

    if args.policy is None and args.demos is not None:
        raise ValueError("--demos is for --policy (the demonstrations the policies follow)")
    if args.policy is not None:
        from silo.checkpoint import read_config, resolve_checkpoint
        from silo.embeddings.policy_frames import collect_from_policies

        if args.demos is None:
            raise ValueError("--policy needs --demos (the demonstrations to follow)")
        if args.carry:
            raise ValueError("--carry is for scripted collection; --policy rollouts grasp as the policy does")
        import torch

        torch.set_num_threads(1)  # 2x128 MLPs and one render per frame: a second thread only contends
        for c in args.policy:
            task = read_config(resolve_checkpoint(Path(c))).task
            if task != args.task:
                raise ValueError(f"--policy {c} is a {task!r} policy, not {args.task!r}")
        frames = collect_from_policies(
            args.policy, args.demos, args.frames, args.seed, args.out, progress=progress, meta_epsilon=args.meta_epsilon
        )
    else:
        frames = collect(args.task, args.frames, args.seed, args.out, progress=progress, carry=args.carry)
    low, high = frames.positions.min(axis=0), frames.positions.max(axis=0)
    print(
        f"wrote {args.out}: {len(frames)} frames of {args.task}, {int(frames.episodes.max()) + 1} rollouts, "
        f"block x {low[0]:+.3f}..{high[0]:+.3f} y {low[1]:+.3f}..{high[1]:+.3f} z {low[2]:.3f}..{high[2]:.3f} m, "
        f"{time.perf_counter() - start:.0f} s"
    )
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    import torch

    from silo.embeddings.dataset import atomic_write, load_many
    from silo.embeddings.position_predictor import heldout_error_line, load_predictor, save_predictor, train

    if args.threads > 0:
        torch.set_num_threads(args.threads)

    def log(epoch: int, stats: dict[str, float]) -> None:
        loss, mean_mm = stats["train_loss"], stats["mean_mm"]
        print(f"epoch {epoch}/{args.epochs}: train loss {loss:.4f}, held-out mean {mean_mm:.1f} mm", flush=True)

    data = args.data[0] if len(args.data) == 1 else args.data
    init = load_predictor(args.init) if args.init else None
    if args.init_data and init is None:
        raise ValueError("--init-data names the frames of the --init predictor; give --init too")
    if args.init_frames_unknown and (init is None or args.init_data):
        raise ValueError("--init-frames-unknown is for --init without --init-data")
    init_data = load_many(args.init_data) if args.init_data else None
    predictor = train(
        data,
        args.epochs,
        args.seed,
        args.batch_size,
        args.lr,
        args.holdout,
        log=log,
        init=init,
        lr_schedule=args.lr_schedule,
        init_data=init_data,
        init_frames_unknown=args.init_frames_unknown,
    )
    out = Path(args.out)
    save_predictor(predictor, out)
    metrics = {**predictor.metrics, "data": [str(d) for d in args.data], "task": predictor.task}
    if args.init_data:
        metrics["init_data"] = [str(d) for d in args.init_data]
    atomic_write(out / "metrics.json", lambda f: f.write((json.dumps(metrics, indent=2) + "\n").encode()))
    print(heldout_error_line(predictor.metrics))
    if "init_split_heldout_mean_mm" in predictor.metrics:
        m = predictor.metrics
        print(
            f"on the init's held-out frames: mean {m['init_split_heldout_mean_mm']:.1f} mm, median "
            f"{m['init_split_heldout_median_mm']:.1f} mm, p90 {m['init_split_heldout_p90_mm']:.1f} mm "
            f"(the init itself: mean {m['init_heldout_mean_mm']:.1f} mm); "
            f"{m['dropped_shared_frames']} frames of --data dropped as identical to frames of --init-data"
        )
    elif args.init_frames_unknown:
        print("--init-frames-unknown: not checked that the init saw none of --data (its held-out error may flatter it)")
    elif init is not None and predictor.metrics["dropped_frame_indices"]:
        print(
            f"{len(predictor.metrics['dropped_frame_indices'])} frames of --data left out, as when --init "
            "was made (identical to frames of its own init)"
        )
    print(f"wrote {out}/model.safetensors, predictor.json, metrics.json")
    return 0
