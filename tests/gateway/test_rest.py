"""The gateway's REST API: in process (httpx ASGI transport) and against a real uvicorn server."""

from __future__ import annotations

import base64
import hashlib
import json
import logging
from collections.abc import AsyncIterator

import httpx
import pytest

from services.core.logs import JsonFormatter
from services.core.settings import ServerSettings
from services.core.version import SERVER_VERSION
from services.gateway.rest import create_app
from services.logic.settings import DEFAULT_RULES
from tests.gateway.conftest import auth, make_core

RED = {
    "session_id": "car-1",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving fast."},
    "environment": {"traffic_light": "red"},
}


def _client(max_body: int = 64 * 1024, **settings: object) -> httpx.AsyncClient:
    app = create_app(ServerSettings(max_body_bytes=max_body), make_core(**settings))
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://guard")


@pytest.fixture
async def client() -> AsyncIterator[httpx.AsyncClient]:
    async with _client() as c:
        yield c


async def test_check_revises_a_red_light_run(client: httpx.AsyncClient) -> None:
    r = await client.post("/v1/guard/check", json=RED, headers=auth("acme"))
    assert r.status_code == 200
    d = r.json()
    # stop_for_red allows stop or decelerate: the fallback is the one closest to the proposed fast driving
    assert d["violation"] and d["revised"] and d["action"]["longitudinal"] == "decelerate"
    assert d["violated"][0]["constraint"] == "stop_for_red" and d["violated"][0]["because"] == [
        "Solid_Red_Light"
    ]
    assert d["prompt"] == "Red light detected. Only actions that stop or decelerate are allowed."
    assert len(d["trace_id"]) == 32 and {"logic", "total"} <= set(d["latency_ms"])


async def test_every_decision_names_its_rules_and_server_version(client: httpx.AsyncClient) -> None:
    red = (await client.post("/v1/guard/check", json=RED, headers=auth("acme"))).json()
    green = RED | {"seq": 2, "timestamp": 0.5, "environment": {"traffic_light": "green"}}
    ok = (await client.post("/v1/guard/check", json=green, headers=auth("acme"))).json()
    expected = hashlib.sha256(DEFAULT_RULES.read_bytes()).hexdigest()[:16]  # `sha256sum FILE | cut -c1-16`
    for d in (red, ok):
        assert d["rules_version"] == expected and d["server_version"] == SERVER_VERSION != ""
    assert red["violation"] and not ok["violation"]
    retry = (await client.post("/v1/guard/check", json=RED, headers=auth("acme"))).json()
    assert retry["rules_version"] == expected  # a replay answers as stored, version included


async def test_auth_and_tenant_isolation(client: httpx.AsyncClient) -> None:
    assert (await client.post("/v1/guard/check", json=RED)).status_code == 401
    r = await client.post("/v1/guard/check", json=RED, headers={"authorization": "Bearer nope"})
    assert r.status_code == 403 and "unknown API key" in r.text and "nope" not in r.text
    r = await client.post("/v1/guard/check", json=RED, headers={"authorization": "Basic abc"})
    assert r.status_code == 401
    assert (await client.post("/v1/guard/check", json=RED, headers=auth("acme"))).status_code == 200
    # The same session id under another tenant is another session: seq 1 is new there, and a reset by the
    # rival does not touch acme's window.
    green = {**RED, "environment": {"traffic_light": "green"}}
    assert (await client.post("/v1/guard/check", json=green, headers=auth("rival"))).status_code == 200
    r = await client.post("/v1/sessions/car-1:reset", headers=auth("rival"))
    assert r.json() == {"reset": True}
    again = await client.post("/v1/guard/check", json=green, headers=auth("acme"))
    assert again.status_code == 409  # acme's seq 1 is still stored, with other content


async def test_retry_reuse_and_reset(client: httpx.AsyncClient) -> None:
    h = auth("acme")
    first = await client.post("/v1/guard/check", json=RED, headers=h)
    retry = await client.post("/v1/guard/check", json=RED, headers=h)
    assert retry.status_code == 200
    drop = ("latency_ms", "trace_id")
    assert {k: v for k, v in retry.json().items() if k not in drop} == {
        k: v for k, v in first.json().items() if k not in drop
    }
    r = await client.post(
        "/v1/guard/check", json={**RED, "environment": {"traffic_light": "green"}}, headers=h
    )
    assert r.status_code == 409 and "seq 1" in r.json()["detail"]
    assert (await client.post("/v1/sessions/car-1:reset", headers=h)).json() == {"reset": True}
    r = await client.post(
        "/v1/guard/check", json={**RED, "environment": {"traffic_light": "green"}}, headers=h
    )
    assert r.status_code == 200 and not r.json()["violation"]


async def test_caller_side_requery_resubmits_for_the_same_seq(client: httpx.AsyncClient) -> None:
    h = auth("acme")
    first = (await client.post("/v1/guard/check", json=RED, headers=h)).json()
    assert first["violation"] and first["prompt"]
    revised = {**RED, "action": {"text": "slow down"}, "options": {"resubmit": True}}
    r = await client.post("/v1/guard/check", json=revised, headers=h)
    assert r.status_code == 200
    d = r.json()
    assert d["strategy"] == "caller" and d["action"]["longitudinal"] == "decelerate" and d["revised"]
    # A resubmitted unsafe answer is replaced again, by the allowed action closest to it.
    unsafe = {**RED, "action": {"text": "speed up"}, "options": {"resubmit": True}}
    d = (await client.post("/v1/guard/check", json=unsafe, headers=h)).json()
    assert d["strategy"] == "conservative" and d["action"]["longitudinal"] == "decelerate"
    # Nothing to resubmit for an unknown seq, or for a seq that needed no revision.
    r = await client.post("/v1/guard/check", json={**revised, "seq": 9}, headers=h)
    assert r.status_code == 404
    ok = {**RED, "seq": 2, "action": {"text": "stop"}}
    assert not (await client.post("/v1/guard/check", json=ok, headers=h)).json()["violation"]
    r = await client.post(
        "/v1/guard/check", json={**ok, "options": {"resubmit": True}, "action": {"text": "x"}}, headers=h
    )
    assert r.status_code == 409 and "needed no revision" in r.text


async def test_batch_gives_each_step_its_own_outcome(client: httpx.AsyncClient) -> None:
    steps = [RED, {**RED, "seq": 2}, {**RED, "seq": 1, "environment": {"traffic_light": "green"}}]
    r = await client.post("/v1/guard/check:batch", json={"steps": steps}, headers=auth("acme"))
    assert r.status_code == 200
    results = r.json()["results"]
    assert [x["status"] for x in results] == [200, 200, 409]
    assert results[0]["decision"]["seq"] == 1 and results[2]["error"] == "Conflict"


async def test_limits() -> None:
    async with _client(max_body=4096, max_batch_steps=2, rate_limit_rps=0.001, rate_limit_burst=3) as c:
        h = auth("acme")
        big = await c.post(
            "/v1/guard/check", content=b"x" * 5000, headers={**h, "content-type": "application/json"}
        )
        assert big.status_code == 413
        batch = await c.post("/v1/guard/check:batch", json={"steps": [RED, RED, RED]}, headers=h)
        assert batch.status_code == 413 and "limit is 2" in batch.text
        many = {**RED, "entities": [{"class": "car", "position": [20, 0]}] * 9}
        r = await c.post("/v1/guard/check", json=many, headers=h)
        assert r.status_code == 413 and "entities" in r.text
        codes = [
            (await c.post("/v1/guard/check", json={**RED, "seq": i}, headers=h)).status_code for i in range(5)
        ]
        assert 429 in codes and codes[0] == 200
        # Another tenant has its own bucket.
        assert (await c.post("/v1/guard/check", json=RED, headers=auth("rival"))).status_code == 200


async def test_bad_input_is_400_with_the_field(client: httpx.AsyncClient) -> None:
    h = auth("acme")
    r = await client.post("/v1/guard/check", json={**RED, "seq": -1}, headers=h)
    assert r.status_code == 400 and r.json()["detail"][0]["loc"] == "seq"
    r = await client.post(
        "/v1/guard/check", content=b"{not json", headers={**h, "content-type": "application/json"}
    )
    assert r.status_code == 400
    r = await client.post("/v1/guard/check", json={**RED, "frame": {"jpeg_b64": "%%%"}}, headers=h)
    assert r.status_code == 400 and "base64" in r.text
    r = await client.post("/v1/guard/check", json={**RED, "frame": {}}, headers=h)
    assert r.status_code == 400
    # A frame to a gateway that runs no perception can never succeed: 400, said plainly.
    frame = {"jpeg_b64": base64.b64encode(b"\xff\xd8\xff").decode()}
    r = await client.post("/v1/guard/check", json={**RED, "frame": frame}, headers=h)
    assert r.status_code == 400 and "perception" in r.text
    # An order the window cannot hold: 400 naming the limit (n must mean n).
    r = await client.post("/v1/guard/check", json={**RED, "seq": 77, "options": {"n": 9}}, headers=h)
    assert r.status_code == 400 and "options.n is 9" in r.text and "at most" in r.text
    # A yaw rate no vehicle turns at (the limit is 3 rad/s either way): 400 naming the field.
    r = await client.post("/v1/guard/check", json={**RED, "seq": 78, "ego": {"yaw_rate": 5.0}}, headers=h)
    assert r.status_code == 400 and r.json()["detail"][0]["loc"] == "ego.yaw_rate"


async def test_revised_decisions_leave_an_audit_record(
    client: httpx.AsyncClient, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="guardad.audit")
    d = (await client.post("/v1/guard/check", json=RED, headers=auth("acme"))).json()
    (record,) = [r for r in caplog.records if r.name == "guardad.audit"]
    audit = json.loads(record.getMessage())
    assert audit["trace_id"] == d["trace_id"] and audit["tenant"] == "acme" and audit["seq"] == 1
    assert audit["base_action"] == "straight/accelerate" and audit["action"] == "straight/decelerate"
    assert audit["violated"][0]["constraint"] == "stop_for_red"
    assert (audit["rules_version"], audit["server_version"]) == (d["rules_version"], d["server_version"])
    assert "key-acme" not in record.getMessage()
    formatted = json.loads(JsonFormatter().format(record))
    assert formatted["logger"] == "guardad.audit" and formatted["trace_id"] == d["trace_id"]


async def test_metrics_and_health(client: httpx.AsyncClient) -> None:
    await client.post("/v1/guard/check", json=RED, headers=auth("acme"))
    await client.post("/v1/guard/check", json=RED)
    text = (await client.get("/metrics")).text
    assert 'guardad_decisions_total{outcome="violation"} 1.0' in text
    assert 'guardad_violations_total{constraint="stop_for_red"} 1.0' in text
    assert 'guardad_revisions_total{strategy="conservative"} 1.0' in text
    assert 'guardad_request_seconds_count{method="/v1/guard/check",status="401",transport="rest"} 1.0' in text
    assert 'guardad_logic_decisions_total{outcome="violation"} 1.0' in text
    assert (await client.get("/health/live")).json() == {"status": "live"}
    assert (await client.get("/health/ready")).status_code == 200
    # The memory store depends on nothing outside the process.
    assert (await client.get("/health/deps")).json() == {"status": "ok", "dependencies": {}}
    assert (await client.get("/docs")).status_code == 200
    assert "/v1/guard/check:batch" in (await client.get("/openapi.json")).json()["paths"]


async def test_against_a_real_uvicorn_server(live_server: str) -> None:
    async with httpx.AsyncClient(base_url=live_server, headers=auth("acme")) as c:
        r = await c.post("/v1/guard/check", json=RED)  # a red light: the closest allowed action
        assert r.status_code == 200 and r.json()["action"]["longitudinal"] == "decelerate"
        r = await c.post("/v1/guard/check", json={**RED, "seq": 2, "environment": {"traffic_light": "green"}})
        assert r.status_code == 200
