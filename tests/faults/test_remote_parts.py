"""Remote parts (the gateway's ``*_target`` settings) that are down or hang: every call ends within its bound,
with a clear error (503/504 naming the part) or, for revision, a degraded-but-safe answer; never a hang.

"Down" is a port nobody listens on (or a server stopped mid-run); "slow" is a gRPC server that accepts every
call and never answers (as a stuck process would).
"""

from __future__ import annotations

import asyncio
import base64
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import grpc
import grpc.aio
import pytest

from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.grpc_service import create_grpc_server as logic_grpc_server
from services.logic.settings import LogicSettings
from tests.faults.conftest import gateway, metric, step
from tests.redis_server import free_port

TIMEOUT_S = 0.4  # GUARDAD_GATEWAY_REMOTE_TIMEOUT_S for these tests
BOUND_S = 2 * TIMEOUT_S + 0.5  # a retry on UNAVAILABLE fits in the timeout; the rest is slack
RSS_ONLY = Path(__file__).resolve().parents[2] / "services" / "logic" / "rulesets" / "rss_only.mln"
JPEG = Path(__file__).resolve().parents[2] / "models" / "test-images" / "bus.jpg"


class _Hang(grpc.GenericRpcHandler):
    """Accepts any method and never answers (until the server stops)."""

    def service(self, handler_call_details: grpc.HandlerCallDetails) -> grpc.RpcMethodHandler[Any, Any]:
        async def hang(request: bytes, context: object) -> bytes:
            await asyncio.sleep(30)
            return b""

        return grpc.unary_unary_rpc_method_handler(hang)


@pytest.fixture
async def hanging() -> AsyncIterator[str]:
    server = grpc.aio.server()
    server.add_generic_rpc_handlers((_Hang(),))
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    try:
        yield f"127.0.0.1:{port}"
    finally:
        await server.stop(0)


@pytest.fixture
async def logic_service() -> AsyncIterator[str]:
    """A real logic service (memory windows) on a free port."""
    core = LogicCore.from_settings(LogicSettings())
    server, port = logic_grpc_server(core, "127.0.0.1:0")
    await server.start()
    try:
        yield f"127.0.0.1:{port}"
    finally:
        await server.stop(0)
        await core.close()


def _down() -> str:
    return f"127.0.0.1:{free_port()}"


async def _timed_post(client: Any, body: dict[str, Any]) -> tuple[Any, float]:
    started = time.monotonic()
    r = await asyncio.wait_for(client.post("/v1/guard/check", json=body), 10.0)
    return r, time.monotonic() - started


@pytest.mark.parametrize("kind", ["down", "slow"])
async def test_logic_down_or_slow_fails_clearly_within_the_bound(kind: str, hanging: str) -> None:
    target = _down() if kind == "down" else hanging
    async with gateway(logic_target=target, remote_timeout_s=TIMEOUT_S) as (client, _core):
        for seq in (1, 2):
            r, elapsed = await _timed_post(client, step("car", seq))
            assert r.status_code in (503, 504), r.text
            assert "logic" in r.json()["detail"]
            assert elapsed < BOUND_S, f"logic {kind}: {elapsed:.2f} s"
        # Without the logic nothing can be answered: not ready (unlike Redis or revision being down).
        ready = await asyncio.wait_for(client.get("/health/ready"), 5.0)
        assert ready.status_code == 503
        deps = await asyncio.wait_for(client.get("/health/deps"), 5.0)
        assert deps.json() == {"status": "degraded", "dependencies": {"logic": False}}


@pytest.mark.parametrize("kind", ["down", "slow"])
async def test_revision_down_or_slow_answers_the_safe_fallback(
    kind: str, hanging: str, logic_service: str
) -> None:
    target = _down() if kind == "down" else hanging
    async with gateway(logic_target=logic_service, revision_target=target, remote_timeout_s=TIMEOUT_S) as (
        client,
        _core,
    ):
        ok, _ = await _timed_post(client, step("car", 1))
        assert ok.status_code == 200 and not ok.json()["violation"]  # no revision needed: unaffected
        body = step("car", 2, red=True) | {"options": {"deadline_ms": 300}}
        r, elapsed = await _timed_post(client, body)
        assert r.status_code == 200, r.text
        d = r.json()
        assert d["revised"] and d["action"]["longitudinal"] in ("stop", "decelerate")
        assert elapsed < 0.3 + BOUND_S, f"revision {kind}: {elapsed:.2f} s"
        # Revisions fall back without the revision service, so the gateway stays ready; deps say why.
        assert (await client.get("/health/ready")).status_code == 200
        deps = (await client.get("/health/deps")).json()
        assert deps == {"status": "degraded", "dependencies": {"logic": True, "revision": False}}
        metrics = (await client.get("/metrics")).text
    assert metric(metrics, "guardad_fallbacks_total", reason="revision_unavailable") == 1
    assert metric(metrics, "guardad_dependency_up", dependency="revision") == 0
    assert metric(metrics, "guardad_dependency_up", dependency="logic") == 1


async def test_logic_service_stopped_mid_run(logic_service: str) -> None:
    core = LogicCore.from_settings(LogicSettings())
    server, port = logic_grpc_server(core, "127.0.0.1:0")
    await server.start()
    async with gateway(logic_target=f"127.0.0.1:{port}", remote_timeout_s=TIMEOUT_S) as (client, _core):
        r, _ = await _timed_post(client, step("car", 1))
        assert r.status_code == 200
        await server.stop(0)
        await core.close()
        r, elapsed = await _timed_post(client, step("car", 2))
        assert r.status_code == 503 and "logic" in r.json()["detail"]
        assert elapsed < BOUND_S


@pytest.mark.parametrize("kind", ["down", "slow"])
async def test_perception_down_or_slow_fails_frames_clearly_but_not_detections(
    kind: str, hanging: str, logic_service: str
) -> None:
    target = _down() if kind == "down" else hanging
    frame = {"jpeg_b64": base64.b64encode(JPEG.read_bytes() if JPEG.exists() else b"\xff\xd8").decode()}
    async with gateway(logic_target=logic_service, perception_target=target, remote_timeout_s=TIMEOUT_S) as (
        client,
        _core,
    ):
        r, elapsed = await _timed_post(client, step("cam", 1) | {"frame": frame})
        assert r.status_code in (503, 504), r.text
        assert "perception" in r.json()["detail"]
        assert elapsed < BOUND_S, f"perception {kind}: {elapsed:.2f} s"
        r, _ = await _timed_post(client, step("cam", 2, entities=[{"class": "car", "position": [30.0, 0.0]}]))
        assert r.status_code == 200, r.text


async def test_a_remote_logic_decision_names_the_logic_services_rules() -> None:
    """rules_version comes from the process that decided: here the logic service, on rules of its own."""
    own = LogicSettings(rules_path=RSS_ONLY)
    core = LogicCore.from_settings(own)
    server, port = logic_grpc_server(core, "127.0.0.1:0")
    await server.start()
    try:
        async with gateway(logic_target=f"127.0.0.1:{port}", remote_timeout_s=TIMEOUT_S) as (client, _core):
            d = (await client.post("/v1/guard/check", json=step("car", 1, red=True))).json()
    finally:
        await server.stop(0)
        await core.close()
    assert (
        d["rules_version"]
        == core.logic.rules.version
        != SafetyLogic.from_settings(LogicSettings()).rules.version
    )
