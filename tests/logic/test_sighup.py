"""A real ``guardad serve logic`` process reloads its rules on SIGHUP: a valid file is put in force, a bad one is
rejected (logged) and the old rules stay, and the server keeps serving throughout."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from services.logic.rules import rules_version
from services.logic.settings import DEFAULT_RULES
from tests.multi_worker import FRESH_CONNECTIONS, settle
from tests.redis_server import ensure_redis_url, free_port, unique_prefix

RULES_A = DEFAULT_RULES.read_text(encoding="utf-8")
RULES_B = RULES_A.replace('"Red light detected."', '"Red light (rule set B)."')


async def _version(client: httpx.AsyncClient, want: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    seen = ""
    while time.monotonic() < deadline:
        seen = (await client.get("/v1/logic/rules")).json()["version"]
        if seen == want:
            break
        await asyncio.sleep(0.05)
    return seen


async def test_sighup_reloads_the_rules_of_a_running_server(tmp_path: Path) -> None:
    path = tmp_path / "rules.mln"
    path.write_text(RULES_A, encoding="utf-8")
    port = free_port()
    env = {
        **os.environ,
        "GUARDAD_PORT": str(port),
        "GUARDAD_GRPC_PORT": str(free_port()),
        "GUARDAD_LOGIC_STORE": "memory",
        "GUARDAD_LOGIC_RULES_PATH": str(path),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "clients.cli", "serve", "logic"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=5.0) as client:
            for _ in range(600):
                try:
                    if (await client.get("/health/ready")).status_code == 200:
                        break
                except httpx.TransportError:
                    pass
                assert proc.poll() is None, "the server exited"
                await asyncio.sleep(0.1)
            assert await _version(client, rules_version(RULES_A), 1.0) == rules_version(RULES_A)

            path.write_text(RULES_B, encoding="utf-8")
            proc.send_signal(signal.SIGHUP)
            assert await _version(client, rules_version(RULES_B), 10.0) == rules_version(RULES_B)

            path.write_text(RULES_B + "\nSolid_Red_Lite => stop_for_red.\n", encoding="utf-8")
            proc.send_signal(signal.SIGHUP)
            await asyncio.sleep(1.0)
            assert proc.poll() is None  # SIGHUP no longer ends the process, whatever the file holds
            assert (await client.get("/v1/logic/rules")).json()["version"] == rules_version(RULES_B)
            step = {"session_id": "s", "seq": 1, "timestamp": 0.0, "action": {"text": "speed up"},
                    "environment": {"traffic_light": "red"}}  # fmt: skip
            decided = (await client.post("/v1/logic/acme/sessions/s/steps", json=step)).json()["decision"]
            assert decided["rules_version"] == rules_version(RULES_B)
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    log = err.decode()
    assert "rules reloaded" in log and "rules not reloaded" in log and "Solid_Red_Lite" in log


async def test_sighup_to_a_multi_worker_server_reloads_every_worker(tmp_path: Path) -> None:
    """The parent passes SIGHUP to each worker (before, it ended the server): every worker then answers B."""
    path = tmp_path / "rules.mln"
    path.write_text(RULES_A, encoding="utf-8")
    port = free_port()
    env = {
        **os.environ,
        "GUARDAD_PORT": str(port),
        "GUARDAD_GRPC_PORT": str(free_port()),
        "GUARDAD_WORKERS": "2",
        "GUARDAD_LOGIC_STORE": "redis",
        "GUARDAD_LOGIC_REDIS_URL": ensure_redis_url(),
        "GUARDAD_LOGIC_REDIS_PREFIX": unique_prefix(),
        "GUARDAD_LOGIC_RULES_PATH": str(path),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "clients.cli", "serve", "logic"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    a, b = rules_version(RULES_A), rules_version(RULES_B)
    try:
        async with httpx.AsyncClient(
            base_url=f"http://127.0.0.1:{port}", timeout=5.0, limits=FRESH_CONNECTIONS
        ) as client:
            assert await settle(client, "/v1/logic/rules", a, proc, 90.0, n=8) == {a}
            await asyncio.sleep(2.0)  # both workers up (each one binds the port when it is ready)
            path.write_text(RULES_B, encoding="utf-8")
            proc.send_signal(signal.SIGHUP)
            assert await settle(client, "/v1/logic/rules", b, proc, 20.0, n=24) == {b}
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert proc.returncode == 0
