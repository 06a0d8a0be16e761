"""State files private to the user who runs silo: folders 0700, files 0600.

A run's state (its checkpoints, the embedded Redis's AOF files holding every stored episode) is
readable by whoever can read the files, password or not. So the folders silo keeps state in are
made 0700 and the files in them 0600, whatever the umask: `make_private_dir` for a folder
(created or tightened), `make_private_tree` for a folder and everything already in it, and
`PRIVATE_UMASK` for a child process (redis-server) whose files should be born private.
Published data (a release under `results/`, demo files) keeps ordinary modes.
"""

from __future__ import annotations

import os
from pathlib import Path

PRIVATE_UMASK = 0o077
"""The umask that makes new files 0600 and new folders 0700."""
DIR_MODE = 0o700
FILE_MODE = 0o600


def make_private_dir(path: str | os.PathLike[str]) -> Path:
    """Create `path` (and missing parents) and make it 0700; returns it. Parents keep their modes."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True, mode=DIR_MODE)
    os.chmod(p, DIR_MODE)
    return p


def make_private_tree(path: str | os.PathLike[str]) -> Path:
    """`make_private_dir(path)`, then every folder below it 0700 and every file 0600 (links untouched)."""
    root = make_private_dir(path)
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames:
            d = Path(dirpath) / name
            if not d.is_symlink():
                os.chmod(d, DIR_MODE)
        for name in filenames:
            f = Path(dirpath) / name
            if not f.is_symlink():
                os.chmod(f, FILE_MODE)
    return root
