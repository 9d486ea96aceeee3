"""``serve``: the perception service as a process (REST + gRPC over one core), and its start-up failure."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import sys
from collections.abc import Callable
from pathlib import Path

import grpc.aio
import httpx
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from services.core.errors import NotReady
from services.perception.server import serve
from services.proto_gen.guardad.v1 import perception_pb2, perception_pb2_grpc

ROOT = Path(__file__).resolve().parents[2]


def free_ports(n: int) -> list[int]:
    """``n`` distinct ports that were free a moment ago (held open together, so never the same one twice)."""
    sockets = [socket.socket() for _ in range(n)]
    try:
        for s in sockets:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in sockets]
    finally:
        for s in sockets:
            s.close()


async def _wait_ready(url: str, proc: asyncio.subprocess.Process) -> None:
    async with httpx.AsyncClient() as client:
        for _ in range(300):
            assert proc.returncode is None, "the server exited during start-up"
            try:
                if (await client.get(url)).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            await asyncio.sleep(0.05)
    raise AssertionError(f"{url} never became ready")


async def test_serve_answers_rest_and_grpc_then_stops_on_sigterm(
    centernet_path: Path, sample: Callable[[str], Path], tmp_path: Path
) -> None:
    bus = sample("bus.jpg").read_bytes()
    port, grpc_port = free_ports(2)
    env = {**os.environ, "GUARDAD_PERCEPTION_MODEL_PATH": str(centernet_path), "PYTHONPATH": str(ROOT)}
    code = (
        "import asyncio; from services.perception.server import serve; "
        f"asyncio.run(serve('127.0.0.1', {port}, {grpc_port}))"
    )
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-c", code, cwd=tmp_path, env=env, stderr=asyncio.subprocess.PIPE
    )
    try:
        await _wait_ready(f"http://127.0.0.1:{port}/health/ready", proc)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as client:
            r = await client.post("/v1/perception/detect", files={"frame": ("bus.jpg", bus, "image/jpeg")})
            assert r.status_code == 200 and "bus" in {e["class"] for e in r.json()["entities"]}
        async with grpc.aio.insecure_channel(f"127.0.0.1:{grpc_port}") as channel:
            health = await health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest())
            assert health.status == health_pb2.HealthCheckResponse.SERVING
            stub = perception_pb2_grpc.PerceptionStub(channel)
            response = await stub.Detect(perception_pb2.DetectRequest(image=bus))
            assert "bus" in {e.cls for e in response.entities}
        proc.send_signal(signal.SIGTERM)
        _, stderr = await asyncio.wait_for(proc.communicate(), timeout=15)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    log = stderr.decode()
    assert f"gRPC on 127.0.0.1:{grpc_port}" in log and "centernet-mobilenetv3" in log
    assert (
        "Finished server process" in log
    )  # uvicorn shut down gracefully before the signal ended the process
    assert proc.returncode == -signal.SIGTERM


async def test_serve_fails_before_binding_when_the_model_is_missing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("GUARDAD_PERCEPTION_MODEL_PATH", str(tmp_path / "absent.onnx"))
    port, grpc_port = free_ports(2)
    with pytest.raises(NotReady, match="does not exist"):
        await serve("127.0.0.1", port, grpc_port)
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # nothing was left listening
    with socket.socket() as s:
        s.bind(("127.0.0.1", grpc_port))
