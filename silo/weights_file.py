"""Weight files with a digest of their tensors: every safetensors file silo writes, verified on load.

safetensors checks a file's structure (header, offsets, sizes) but not its numbers: a few KB of
random bytes inside the tensor data still load. So each file silo writes (checkpoints, learner
checkpoints, releases, position predictors) carries `DIGEST_KEY` in its safetensors metadata:
the SHA-256 of its tensors (`tensors_digest`), and `load_tensors` recomputes it and raises
`WeightsFileError` (one line naming the file) when it differs.

Files without a digest (written before digests existed) still load, with one logged warning
naming the file, since nothing can be verified for them; `python -m silo.weights_file FILE...`
adds the digest to such files (tensors unchanged). The released policies under `results/` carry
one. The digest guards against corruption (disk, copy, truncation mid-tensor), not against a
deliberate edit: whoever can rewrite a file can rewrite its digest.
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import save

log = logging.getLogger(__name__)

DIGEST_KEY = "silo.tensors_sha256"
"""The safetensors metadata key holding `tensors_digest` (hex)."""


class WeightsFileError(ValueError):
    """A weights file that cannot be used; the message names the file and the problem (one line)."""

    def __init__(self, path: str | os.PathLike[str], problem: str) -> None:
        self.path, self.problem = str(path), problem
        super().__init__(f"{self.path}: {problem}")


def tensors_digest(tensors: Mapping[str, torch.Tensor]) -> str:
    """SHA-256 (hex) over the tensors in name order: each one's name, dtype, shape and raw bytes."""
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def tensors_bytes(tensors: Mapping[str, torch.Tensor], metadata: Mapping[str, str] | None = None) -> bytes:
    """A safetensors file's bytes for `tensors`, with their digest (and `metadata`) in its header."""
    contiguous = {k: v.detach().contiguous() for k, v in tensors.items()}
    return save(contiguous, metadata={**(metadata or {}), DIGEST_KEY: tensors_digest(contiguous)})


def save_tensors(
    tensors: Mapping[str, torch.Tensor], path: str | os.PathLike[str], metadata: Mapping[str, str] | None = None
) -> Path:
    """Write `tensors` with their digest to `path` atomically (a temporary file renamed over it).

    The file's mode is the temporary file's, 0600: a caller publishing it (a release) sets its own."""
    target = Path(path)
    data = tensors_bytes(tensors, metadata)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def read_tensors(path: str | os.PathLike[str]) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """(tensors, metadata) of a safetensors file, unverified; `WeightsFileError` if unreadable."""
    try:
        with safe_open(str(path), framework="pt") as f:
            metadata = dict(f.metadata() or {})
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as exc:  # safetensors raises several types for a bad file
        raise WeightsFileError(path, f"unreadable weights: {str(exc).splitlines()[0] if str(exc) else exc!r}") from exc
    return tensors, metadata


def load_tensors(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """The tensors of a safetensors file, verified against its digest.

    Raises `WeightsFileError` for an unreadable file or a digest that does not match its tensors
    (corrupt data); a file without a digest loads with a warning (see the module docstring)."""
    tensors, metadata = read_tensors(path)
    want = metadata.get(DIGEST_KEY)
    if want is None:
        log.warning("%s: no tensor digest (a file from before digests): its data cannot be verified", path)
    elif tensors_digest(tensors) != want:
        raise WeightsFileError(path, "tensor data does not match the file's digest (corrupt or altered)")
    return tensors


def add_digest(path: str | os.PathLike[str]) -> bool:
    """Give a digest-less file its digest (tensors and other metadata unchanged, mode kept);
    returns False when it already has a correct one. `WeightsFileError` if it has a wrong one."""
    tensors, metadata = read_tensors(path)
    if DIGEST_KEY in metadata:
        load_tensors(path)  # raises for a wrong digest
        return False
    mode = os.stat(path).st_mode & 0o777
    save_tensors(tensors, path, metadata)
    os.chmod(path, mode)
    if tensors_digest(load_tensors(path)) != tensors_digest(tensors):
        raise WeightsFileError(path, "rewritten file does not hold the same tensors")
    return True


def main(argv: list[str] | None = None) -> int:
    """`python -m silo.weights_file FILE...`: add the digest to each digest-less file."""
    parser = argparse.ArgumentParser(description="add a tensor digest to safetensors files that lack one")
    parser.add_argument("files", nargs="+")
    args = parser.parse_args(argv)
    for file in args.files:
        print(f"{file}: {'digest added' if add_digest(file) else 'already has its digest'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
