"""The layers point one way: `silo/` (the library) never imports `services/` (processes, CLIs)."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import silo

ROOT = Path(__file__).resolve().parents[1]

CHECK = """
import importlib, pkgutil, sys
sys.modules["services"] = None  # any import of services (or services.x) raises ImportError
import pytest

import silo
names = [m.name for m in pkgutil.walk_packages(silo.__path__, "silo.") if not m.name.endswith("__main__")]
for name in names:
    importlib.import_module(name)
print(len(names))
"""


def _library_modules() -> list[str]:
    return [m.name for m in pkgutil.walk_packages(silo.__path__, "silo.") if not m.name.endswith("__main__")]


def test_every_silo_module_imports_without_services() -> None:
    # the gRPC modules are generated (git-ignored); a no-op when they are up to date
    subprocess.run([sys.executable, str(ROOT / "scripts" / "gen_proto.py")], check=True, cwd=ROOT, timeout=300)
    done = subprocess.run([sys.executable, "-c", CHECK], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    assert int(done.stdout.strip().splitlines()[-1]) == len(_library_modules()) > 20


def test_no_silo_source_names_services_in_an_import() -> None:
    """Lazy imports inside functions count too: no `import services` / `from services` in silo/."""
    offenders = []
    for path in (ROOT / "silo").rglob("*.py"):
        for i, line in enumerate(path.read_text().splitlines(), 1):
            words = line.strip().split()
            if len(words) >= 2 and words[0] in ("import", "from") and words[1].split(".")[0] == "services":
                offenders.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert offenders == []


def test_library_cli_sends_distributed_training_to_the_console_script(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`python -m silo` is the library's command line; `silo train --distributed` is the console
    script's (`services.cli`), and the library's says so in one line instead of training locally."""
    from silo.cli import main

    assert main(["train", "--out", str(tmp_path / "run"), "--distributed"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --distributed needs the services") and "silo" in err
    assert not (tmp_path / "run").exists()
