"""Checks that training and held-out demonstration files share no demonstration.

A demonstration is identified twice over: by its generator seed (`Demonstration.meta["seed"]`,
which re-creates it alone, `silo.demos.splits`) and by the digest of its frames
(`frames_digest([demo])`), which catches a repeat however the file was made. `repeated` reports
the first training demonstration that matches a held-out one on either; `prefix_mismatch` checks
that a larger pool starts with a given file's demonstrations (equal digests, in order), as the
demo-count ablation's 100-demo pool must start with the default train split.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from silo.demos.format import Demonstration, frames_digest, load_demos

__all__ = ["check_disjoint", "demo_digest", "prefix_mismatch", "repeated"]


def demo_digest(demo: Demonstration) -> str:
    """The SHA-256 (hex) of one demonstration's frames (`frames_digest` of it alone)."""
    return frames_digest([demo])


def repeated(train: Sequence[Demonstration], test: Sequence[Demonstration]) -> str | None:
    """None when no demonstration of `train` has the seed or the frames of one of `test`; else
    which one repeats (`train demo 3 (seed 123) = test demo 0: same seed and frames`)."""
    seeds = {d.meta["seed"]: d.index for d in test if "seed" in d.meta}
    digests = {demo_digest(d): d.index for d in test}
    for demo in train:
        seed = demo.meta.get("seed")
        by_seed = seeds.get(seed) if seed is not None else None
        by_frames = digests.get(demo_digest(demo))
        if by_seed is None and by_frames is None:
            continue
        what = (
            "same seed and frames"
            if by_seed is not None and by_frames is not None
            else ("same seed" if by_seed is not None else "same frames")
        )
        other = by_seed if by_seed is not None else by_frames
        return f"train demo {demo.index} (seed {seed}) = test demo {other}: {what}"
    return None


def check_disjoint(train: str | os.PathLike[str], test: str | os.PathLike[str]) -> str | None:
    """`repeated` on two files (`DemoFileError` if one cannot be read); the message names them."""
    problem = repeated(load_demos(train), load_demos(test))
    return None if problem is None else f"{train} and {test} overlap: {problem}"


def prefix_mismatch(pool: str | os.PathLike[str], head: str | os.PathLike[str]) -> str | None:
    """None when the first demonstrations of `pool` are those of `head` (equal frames digests, in
    order); else the first that differs."""
    pool_demos, head_demos = load_demos(pool), load_demos(head)
    if len(pool_demos) < len(head_demos):
        return f"{pool} holds {len(pool_demos)} demonstrations, fewer than the {len(head_demos)} of {head}"
    for ours, theirs in zip(pool_demos, head_demos, strict=False):
        if demo_digest(ours) != demo_digest(theirs):
            return f"{pool} demo {ours.index} differs from {head} demo {theirs.index}"
    return None
