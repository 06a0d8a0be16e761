"""Stand-ins for the public images docker-compose.yml pulls, built from Debian packages.

No container registry is needed: a Debian bookworm root filesystem made with `debootstrap` is
imported as `silo-standin/debian:bookworm`, and the python / redis / prometheus stand-ins are
built on it from the Dockerfiles beside this module (Debian's packages of each). Every image
carries a label with a hash of its recipe; an image whose label matches is reused, so only the
first run on a machine pays for debootstrap and the apt installs.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent / "standins"
LABEL = "org.silo.standin.recipe"
DEBIAN_IMAGE = "silo-standin/debian:bookworm"
DEBIAN_MIRROR = "http://deb.debian.org/debian"


@dataclass(frozen=True)
class Standins:
    """The stand-in image names, passed to compose as SILO_BASE_IMAGE / SILO_*_IMAGE."""

    python: str
    redis: str
    prometheus: str


def _docker(*args: str, capture: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["docker", *args], capture_output=capture, text=True, check=False)


def _label(image: str) -> str | None:
    done = _docker("image", "inspect", "-f", '{{index .Config.Labels "' + LABEL + '"}}', image)
    return done.stdout.strip() if done.returncode == 0 else None


def _debian(recipe: str) -> None:
    """debootstrap a minimal bookworm and `docker import` it (root and debootstrap needed)."""
    if _label(DEBIAN_IMAGE) == recipe:
        return
    if shutil.which("debootstrap") is None:
        raise RuntimeError("debootstrap is missing: apt-get install debootstrap (make compose-test installs it)")
    with tempfile.TemporaryDirectory(prefix="silo-standin-") as tmp:
        root = Path(tmp) / "rootfs"
        done = subprocess.run(
            ["debootstrap", "--variant=minbase", "bookworm", str(root), DEBIAN_MIRROR],
            capture_output=True,
            text=True,
            check=False,
        )
        if done.returncode != 0:
            raise RuntimeError(f"debootstrap failed:\n{done.stdout[-2000:]}{done.stderr[-2000:]}")
        for junk in ("var/cache/apt/archives", "var/lib/apt/lists"):
            for p in (root / junk).glob("*"):
                if p.is_file():
                    p.unlink()
        tar = subprocess.Popen(["tar", "-C", str(root), "-c", "."], stdout=subprocess.PIPE)
        imp = subprocess.run(
            ["docker", "import", "-c", 'CMD ["bash"]', "-c", f"LABEL {LABEL}={recipe}", "-", DEBIAN_IMAGE],
            stdin=tar.stdout,
            capture_output=True,
            text=True,
            check=False,
        )
        tar.wait()
        if imp.returncode != 0 or tar.returncode != 0:
            raise RuntimeError(f"docker import of the bookworm root filesystem failed: {imp.stderr.strip()}")


def _build(name: str, recipe: str) -> str:
    image = f"silo-standin/{name}:bookworm"
    if _label(image) == recipe:
        return image
    with tempfile.TemporaryDirectory(prefix="silo-standin-ctx-") as ctx:
        done = _docker(
            "build",
            "--network",
            "host",
            "--build-arg",
            f"DEBIAN_IMAGE={DEBIAN_IMAGE}",
            "--label",
            f"{LABEL}={recipe}",
            "-t",
            image,
            "-f",
            str(HERE / f"{name}.Dockerfile"),
            ctx,
        )
    if done.returncode != 0:
        raise RuntimeError(f"building the {name} stand-in failed:\n{done.stdout[-3000:]}{done.stderr[-3000:]}")
    return image


def ensure_standins() -> Standins:
    """Build (or reuse) the stand-in images; returns their names."""
    base = hashlib.sha256(f"bookworm minbase {DEBIAN_MIRROR}".encode()).hexdigest()[:16]
    _debian(base)
    names: dict[str, str] = {}
    for name in ("python", "redis", "prometheus"):
        text = (HERE / f"{name}.Dockerfile").read_text()
        recipe = hashlib.sha256(f"{base}\n{text}".encode()).hexdigest()[:16]
        names[name] = _build(name, recipe)
    return Standins(**names)
