"""A base install works: ``pip install .`` without extras, in a fresh virtual environment, gives a working
``guardad --help``, decides a step through ``guardad check`` and serves detections, while a frame is answered
400 naming the missing extra; the client package (``clients/python``) comes with it. The client's own install,
alone: tests/test_client_install.py.

The project is copied (its sources and packaging files only) and installed from PyPI with pip's cache, so a
repeated run takes about a minute on 2 cores; the first one downloads the base dependencies.
"""

from __future__ import annotations

import base64
import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.gateway_process import RED_STEP, gateway_env, running_gateway

ROOT = Path(__file__).resolve().parents[1]
STEP = RED_STEP

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def base_install(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    """The bin/ folder of a fresh virtual environment with the project installed without extras."""
    where = tmp_path_factory.mktemp("base-install")
    source = where / "src"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    for package in ("services", "clients"):
        shutil.copytree(
            ROOT / package,
            source / package,
            ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"),
        )
    venv = where / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    pip = [str(venv / "bin" / "python"), "-m", "pip", "--disable-pip-version-check", "--no-input"]
    result = subprocess.run([*pip, "install", "-q", str(source)], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr[-4000:]
    yield venv / "bin"


def run(bin_dir: Path, *args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [str(bin_dir / args[0]), *args[1:]],
        input=stdin,
        capture_output=True,
        text=True,
        timeout=120,
        env=gateway_env(),
        cwd=bin_dir.parent,  # not the repository: the installed package, nothing else
    )


def test_no_extra_is_installed(base_install: Path) -> None:
    probe = "import importlib.util as u; print([m for m in ('cv2', 'onnxruntime', 'PIL', 'torch') if u.find_spec(m)])"
    assert run(base_install, "python", "-c", probe).stdout.strip() == "[]"


def test_the_client_package_comes_with_it(base_install: Path) -> None:
    """The server distribution bundles guardad_client (its error table is the services'; the CLI calls
    servers through it), installed once: the copy the services read is the client's own."""
    probe = (
        "import guardad_client, services.core.errors as e; "
        "assert e.GuardError is guardad_client.GuardError; print(guardad_client.__file__)"
    )
    result = run(base_install, "python", "-c", probe)
    assert result.returncode == 0, result.stderr
    assert "site-packages/guardad_client/" in result.stdout


def test_help_and_one_step_through_check(base_install: Path) -> None:
    helped = run(base_install, "guardad", "--help")
    assert helped.returncode == 0, helped.stderr
    assert "serve" in helped.stdout and "check" in helped.stdout
    checked = run(base_install, "guardad", "check", "-", stdin=json.dumps(STEP))
    assert checked.returncode == 0, checked.stderr
    decision = json.loads(checked.stdout)
    assert decision["violation"] is True and decision["violated"][0]["constraint"] == "stop_for_red"
    assert decision["action"]["lateral"] == "straight" and decision["action"]["longitudinal"] == "decelerate"


def test_the_gateway_serves_detections_and_names_the_missing_extra(base_install: Path) -> None:
    env = gateway_env(GUARDAD_GATEWAY_AUTH_DISABLED="true")
    with running_gateway([str(base_install / "guardad")], env, base_install.parent) as gateway:
        url = gateway.url
        decided = httpx.post(f"{url}/v1/guard/check", json=STEP, timeout=10)
        assert decided.status_code == 200 and decided.json()["violation"] is True
        frame = {"jpeg_b64": base64.b64encode(b"\xff\xd8\xff").decode()}
        refused = httpx.post(f"{url}/v1/guard/check", json={**STEP, "seq": 2, "frame": frame}, timeout=10)
        assert refused.status_code == 400 and refused.json()["error"] == "InvalidInput"
        assert "pip install 'guardad[perception]'" in refused.json()["detail"]
