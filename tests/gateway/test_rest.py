"""The embedded gateway's REST API, in process and against a real uvicorn server."""

from __future__ import annotations

import asyncio
import socket

import httpx
import pytest
import uvicorn

from services.core.settings import ServerSettings
from services.gateway.core import GatewayCore
from services.gateway.rest import create_app
from services.logic.core import LogicCore
from services.logic.settings import LogicSettings

RED = {
    "session_id": "car-1",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving fast."},
    "environment": {"traffic_light": "red"},
}


def _app(max_body: int = 8 * 1024 * 1024) -> object:
    return create_app(
        ServerSettings(max_body_bytes=max_body),
        GatewayCore(LogicCore.from_settings(LogicSettings(store="memory"))),
    )


@pytest.fixture
async def client() -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=_app(4096))  # type: ignore[arg-type]
    async with httpx.AsyncClient(transport=transport, base_url="http://guard") as c:
        yield c  # type: ignore[misc]


async def test_check_revises_a_red_light_run(client: httpx.AsyncClient) -> None:
    r = await client.post("/v1/guard/check", json=RED)
    assert r.status_code == 200
    d = r.json()
    assert d["violation"] and d["revised"] and d["action"]["longitudinal"] == "stop"
    assert d["violated"][0]["constraint"] == "stop_for_red"
    assert d["prompt"] == "Red light detected. Only actions that stop or decelerate are allowed."


async def test_errors_are_4xx_with_reasons(client: httpx.AsyncClient) -> None:
    r = await client.post("/v1/guard/check", json={**RED, "seq": -1})
    assert r.status_code == 400 and r.json()["detail"][0]["loc"] == "seq"
    r = await client.post(
        "/v1/guard/check", content=b"{not json", headers={"content-type": "application/json"}
    )
    assert r.status_code == 400
    first = await client.post("/v1/guard/check", json=RED)
    assert first.status_code == 200
    retry = await client.post("/v1/guard/check", json=RED)
    assert retry.status_code == 200
    without_latency = [{k: v for k, v in r.json().items() if k != "latency_ms"} for r in (first, retry)]
    assert without_latency[0] == without_latency[1]  # an identical retry gets the same decision
    r = await client.post("/v1/guard/check", json={**RED, "environment": {"traffic_light": "green"}})
    assert r.status_code == 409 and "seq 1" in r.json()["detail"]
    r = await client.post("/v1/sessions/car-1:reset")
    assert r.status_code == 200 and r.json() == {"reset": True}
    r = await client.post("/v1/guard/check", json={**RED, "environment": {"traffic_light": "green"}})
    assert r.status_code == 200 and not r.json()["violation"]
    r = await client.post(
        "/v1/guard/check", content=b"x" * 5000, headers={"content-type": "application/json"}
    )
    assert r.status_code == 413


async def test_metrics_count_decisions(client: httpx.AsyncClient) -> None:
    assert (await client.post("/v1/guard/check", json=RED)).status_code == 200
    text = (await client.get("/metrics")).text
    assert 'guardad_logic_decisions_total{outcome="violation"} 1.0' in text
    assert "guardad_logic_degraded_total 0.0" in text


async def test_health(client: httpx.AsyncClient) -> None:
    assert (await client.get("/health/live")).json() == {"status": "live"}
    assert (await client.get("/health/ready")).status_code == 200


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_against_a_real_uvicorn_server() -> None:
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(_app(), host="127.0.0.1", port=port, log_level="warning"))  # type: ignore[arg-type]
    task = asyncio.create_task(server.serve())
    try:
        for _ in range(100):
            if server.started:
                break
            await asyncio.sleep(0.05)
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as c:
            r = await c.post("/v1/guard/check", json=RED)
            assert r.status_code == 200 and r.json()["action"]["longitudinal"] == "stop"
            r = await c.post(
                "/v1/guard/check", json={**RED, "seq": 2, "environment": {"traffic_light": "green"}}
            )
            assert r.status_code == 200
    finally:
        server.should_exit = True
        await task
