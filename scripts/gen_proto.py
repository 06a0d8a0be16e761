"""Generate the Python gRPC code of `proto/silo/v1/*.proto` into `silo/_proto/silo/v1/`.

Run by `make setup`; the output is not committed. Idempotent and fast: a stamp file holds a hash
of the .proto files, this script and the grpcio-tools version, and nothing is regenerated while it
matches (a no-op run takes a few milliseconds and never imports grpc_tools). Generation goes to a
temporary folder that replaces the output folder in one rename, so an interrupted run never
leaves half-written modules; concurrent runs take turns on a lock file in the temp directory.

The generated `*_pb2_grpc.py` imports its messages as `from silo.v1 import weights_pb2`; that is
rewritten to `from silo._proto.silo.v1 import weights_pb2` so the code works as a subpackage of
`silo`.

    python scripts/gen_proto.py [--force] [--check]

--check exits 1 (and writes nothing) when the generated code is missing or out of date.
"""

from __future__ import annotations

import argparse
import fcntl
import hashlib
import importlib.metadata
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROTO_ROOT = ROOT / "proto"
PKG_ROOT = ROOT / "silo" / "_proto"
OUT = PKG_ROOT / "silo"
STAMP = OUT / ".stamp"
PY_PREFIX = "silo._proto"


def proto_files() -> list[Path]:
    return sorted((PROTO_ROOT / "silo").rglob("*.proto"))


def fingerprint() -> str:
    """Hash of every input of the generation (sources, this script, the generator version)."""
    h = hashlib.sha256()
    try:
        h.update(importlib.metadata.version("grpcio-tools").encode())
    except importlib.metadata.PackageNotFoundError:
        h.update(b"grpcio-tools missing")
    h.update(Path(__file__).read_bytes())
    for p in proto_files():
        h.update(p.relative_to(PROTO_ROOT).as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def up_to_date(fp: str) -> bool:
    return STAMP.is_file() and STAMP.read_text().strip() == fp


def _fix_imports(folder: Path) -> None:
    """`from silo.v1 import x_pb2` -> `from silo._proto.silo.v1 import x_pb2` (also `import silo.v1.x_pb2`)."""
    pattern = re.compile(r"^(from|import) (silo\.v\d+)(\b)", re.MULTILINE)
    for path in folder.rglob("*.py*"):
        if path.suffix not in (".py", ".pyi"):
            continue
        text = path.read_text()
        fixed = pattern.sub(lambda m: f"{m.group(1)} {PY_PREFIX}.{m.group(2)}{m.group(3)}", text)
        if fixed != text:
            path.write_text(fixed)


def generate() -> None:
    from grpc_tools import protoc  # imported only when there is work to do

    files = proto_files()
    if not files:
        raise SystemExit(f"no .proto files under {PROTO_ROOT / 'silo'}")
    PKG_ROOT.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".gen.tmp", dir=PKG_ROOT))
    try:
        include = Path(protoc.__file__).parent / "_proto"  # well-known types (google/protobuf/*.proto)
        args = [
            "grpc_tools.protoc",
            f"-I{PROTO_ROOT}",
            f"-I{include}",
            f"--python_out={tmp}",
            f"--pyi_out={tmp}",
            f"--grpc_python_out={tmp}",
            *(str(p) for p in files),
        ]
        rc = protoc.main(args)
        if rc != 0:
            raise SystemExit(f"protoc failed with exit code {rc}")
        gen = tmp / "silo"
        for folder in [gen, *(d for d in gen.rglob("*") if d.is_dir())]:
            (folder / "__init__.py").touch()
        _fix_imports(gen)
        (gen / ".stamp").write_text(fingerprint() + "\n")
        old = PKG_ROOT / ".old.tmp-silo"
        if old.exists():
            shutil.rmtree(old)
        if OUT.exists():
            os.replace(OUT, old)
        os.replace(gen, OUT)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="regenerate even if up to date")
    parser.add_argument("--check", action="store_true", help="exit 1 if missing or stale; write nothing")
    args = parser.parse_args(argv)
    fp = fingerprint()
    fresh = up_to_date(fp)
    if args.check:
        if not fresh:
            print(f"{OUT.relative_to(ROOT)} is missing or stale: run python scripts/gen_proto.py", file=sys.stderr)
        return 0 if fresh else 1
    if fresh and not args.force:
        return 0
    PKG_ROOT.mkdir(parents=True, exist_ok=True)
    tag = hashlib.sha256(str(ROOT).encode()).hexdigest()[:12]
    lock_path = Path(tempfile.gettempdir()) / f"silo-gen-proto-{tag}.lock"
    with lock_path.open("w") as lock:  # concurrent runs (parallel test workers) take turns
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not args.force and up_to_date(fp):
            return 0  # another run generated it meanwhile
        generate()
    print(f"generated {OUT.relative_to(ROOT)} from {len(proto_files())} proto file(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
