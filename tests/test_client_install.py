"""The slim client installs alone: ``pip install ./clients/python`` in a fresh virtual environment brings httpx,
grpcio and protobuf and nothing of the servers (no FastAPI, Redis, SciPy, uvicorn, pydantic, grpcio-status,
googleapis' google.rpc), and that client decides steps against a real gateway, started from this environment on
free ports: over REST, over gRPC (Check, CheckBatch, StreamSession), and decodes a gRPC error's details with
protobuf alone.

The client's folder is copied (pip builds in the source tree) and installed with pip's configured indexes and
cache; a repeated run takes some 20 seconds on 2 cores.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.gateway_process import RED_STEP, Gateway, gateway_env, running_gateway

ROOT = Path(__file__).resolve().parents[1]
KEY = "vehicle-key"
STEP = RED_STEP
# Run by the client environment's interpreter: every call the vehicle side makes, one JSON line of results.
PROBE = """
import asyncio, importlib.util, json, sys
import guardad_client
from guardad_client import AsyncGuardClient, Forbidden, GuardClient

url, target, key, step = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
out = {"file": guardad_client.__file__}
out["present"] = [m for m in ("services", "fastapi", "redis", "scipy", "uvicorn", "pydantic", "grpc_status",
                              "google.rpc") if importlib.util.find_spec(m) is not None]
with GuardClient(url, api_key=key) as rest:
    out["rest"] = rest.check(step).to_dict()
with GuardClient(url, api_key=key, transport="grpc", grpc_target=target) as grpc:
    out["grpc"] = grpc.check({**step, "seq": 2}).to_dict()
    out["batch"] = [i.to_dict() for i in grpc.check_batch([{**step, "seq": 3}, {**step, "seq": 1, "action": {"text": "stop"}}])]
with GuardClient(url, api_key="wrong", transport="grpc", grpc_target=target, retries=0) as stranger:
    try:
        stranger.check(step)
    except Forbidden as exc:
        out["forbidden"] = type(exc).__name__


async def stream():
    async with AsyncGuardClient(url, api_key=key, transport="grpc", grpc_target=target) as guard:
        steps = ({**step, "session_id": "car-2", "seq": s, "timestamp": s * 0.1} for s in (1, 2, 3))
        return [d.seq async for d in guard.stream(steps)]

out["stream"] = asyncio.run(stream())
print(json.dumps(out))
"""

pytestmark = pytest.mark.slow


def _clean_env() -> dict[str, str]:
    # Nothing of this checkout may leak into the client's environment (PYTHONPATH would put services on it).
    return {k: v for k, v in os.environ.items() if not k.startswith(("GUARDAD_", "PYTHON"))}


@pytest.fixture(scope="module")
def client_python(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The interpreter of a fresh virtual environment with only ``clients/python`` installed."""
    where = tmp_path_factory.mktemp("client-install")
    source = where / "src"
    shutil.copytree(
        ROOT / "clients" / "python",
        source,
        ignore=shutil.ignore_patterns("__pycache__", "build", "*.egg-info"),
    )
    venv = where / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    pip = [str(python), "-m", "pip", "--disable-pip-version-check", "--no-input"]
    result = subprocess.run(
        [*pip, "install", "-q", str(source)], capture_output=True, text=True, timeout=900, env=_clean_env()
    )
    assert result.returncode == 0, result.stderr[-4000:]
    return python


@pytest.fixture(scope="module")
def gateway() -> Iterator[Gateway]:
    """A real gateway (``guardad serve``, this environment's) on free ports, with one API key."""
    env = gateway_env(
        GUARDAD_GATEWAY_API_KEYS=f"{KEY}=fleet",
        GUARDAD_LOGIC_STORE="memory",
        GUARDAD_GATEWAY_PERCEPTION="false",  # the steps carry their detections
    )
    with running_gateway([sys.executable, "-m", "clients.cli"], env, ROOT) as served:
        yield served


def test_the_client_alone_decides_over_rest_and_grpc(client_python: Path, gateway: Gateway) -> None:
    url, target = gateway
    result = subprocess.run(
        [str(client_python), "-c", PROBE, url, target, KEY, json.dumps(STEP)],
        capture_output=True,
        text=True,
        timeout=120,
        env=_clean_env(),
        cwd=client_python.parent,  # not the repository: the installed package, nothing else
    )
    assert result.returncode == 0, result.stderr[-4000:]
    out = json.loads(result.stdout)
    assert Path(out["file"]).is_relative_to(client_python.parent.parent)  # the venv's copy
    assert out["present"] == []  # none of the servers' packages, nor google.rpc: details decode with protobuf
    for transport in ("rest", "grpc"):
        decision = out[transport]
        assert decision["violation"] is True and decision["violated"][0]["constraint"] == "stop_for_red"
        assert decision["action"]["longitudinal"] == "decelerate" and decision["trace_id"]
    assert [out["rest"]["seq"], out["grpc"]["seq"]] == [1, 2]
    decided, stale = out["batch"]
    assert decided["decision"]["seq"] == 3 and decided["status"] == 200
    assert stale["decision"] is None and stale["status"] == 409 and stale["error"] == "Conflict"
    assert out["forbidden"] == "Forbidden"  # from the ErrorInfo reason, read without grpcio-status
    assert out["stream"] == [1, 2, 3]
