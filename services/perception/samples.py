"""Real street photos for tests and benchmarks, taken from registry packages at run time (never committed).

- ``bus.jpg`` (a bus and people on a street, 810x1080): ``ultralytics/assets/bus.jpg`` inside the ultralytics
  wheel from PyPI (downloaded with ``pip download --no-deps``, one file extracted, never installed).
- ``dog.jpg`` (a bicycle, a dog and a truck, 768x576): ``/usr/share/darknet/data/dog.jpg`` from Debian's
  ``darknet`` package, read in place when installed, else ``apt-get download`` + ``dpkg -x``.

Both are cached under ``<models dir>/test-images/``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

from .models import models_dir

ULTRALYTICS = "ultralytics==8.4.190"
DARKNET_DOG = Path("/usr/share/darknet/data/dog.jpg")
SAMPLES = ("bus.jpg", "dog.jpg")


class SampleUnavailable(RuntimeError):
    """A sample photo could not be fetched (registry unreachable, tool missing); the message says why."""


def sample_image(name: str, cache: Path | None = None) -> Path:
    """Path to the cached sample ``name`` (one of :data:`SAMPLES`), fetching it on first use."""
    if name not in SAMPLES:
        raise ValueError(f"unknown sample {name!r}; expected one of {SAMPLES}")
    folder = (cache or models_dir()) / "test-images"
    target = folder / name
    if target.is_file() and target.stat().st_size > 0:
        return target
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=folder, prefix=".fetch-") as tmp:
        found = _fetch_bus(Path(tmp)) if name == "bus.jpg" else _fetch_dog(Path(tmp))
        staged = Path(tmp) / f"{name}.part"
        shutil.copyfile(found, staged)
        staged.replace(target)
    return target


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    try:
        return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SampleUnavailable(f"`{' '.join(cmd)}` could not run: {exc}") from exc


def _fetch_bus(tmp: Path) -> Path:
    pip = [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet", ULTRALYTICS, "-d", str(tmp)]
    result = _run(pip, tmp)
    wheels = list(tmp.glob("ultralytics-*.whl"))
    if result.returncode != 0 or not wheels:
        raise SampleUnavailable(f"pip download {ULTRALYTICS} failed: {result.stderr.strip()[-500:]}")
    out = tmp / "bus.jpg"
    with zipfile.ZipFile(wheels[0]) as wheel:
        out.write_bytes(wheel.read("ultralytics/assets/bus.jpg"))
    return out


def _fetch_dog(tmp: Path) -> Path:
    if DARKNET_DOG.is_file():
        return DARKNET_DOG
    if shutil.which("apt-get") is None or shutil.which("dpkg") is None:
        raise SampleUnavailable("dog.jpg needs Debian's darknet package, and apt-get/dpkg are not available")
    result = _run(["apt-get", "download", "darknet"], tmp)
    if result.returncode != 0 and hasattr(os, "geteuid") and os.geteuid() == 0:
        # A fresh machine may have no package lists yet.
        _run(["apt-get", "update", "-qq"], tmp)
        result = _run(["apt-get", "download", "darknet"], tmp)
    debs = list(tmp.glob("darknet_*.deb"))
    if result.returncode != 0 or not debs:
        raise SampleUnavailable(f"apt-get download darknet failed: {result.stderr.strip()[-500:]}")
    root = tmp / "darknet"
    unpacked = _run(["dpkg", "-x", str(debs[0]), str(root)], tmp)
    out = root / DARKNET_DOG.relative_to("/")
    if unpacked.returncode != 0 or not out.is_file():
        raise SampleUnavailable(
            f"dpkg -x found no {DARKNET_DOG} in {debs[0].name}: {unpacked.stderr.strip()}"
        )
    return out
