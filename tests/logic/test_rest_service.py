"""The logic service's REST API, in process (httpx.ASGITransport) over a LogicCore with the memory store."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from services.core.settings import ServerSettings
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.rest import create_app
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore

LOGIC = SafetyLogic.from_settings(LogicSettings())
BASE = "/v1/logic/acme/sessions/car-1"


def _step(seq: int, **fields: Any) -> dict[str, Any]:
    return {
        "session_id": "car-1",
        "seq": seq,
        "timestamp": seq * 0.5,
        "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving fast."},
        "environment": {"traffic_light": "red"},
        **fields,
    }


class UnreachableStore(MemoryWindowStore):
    """A store whose backend (named as Redis is) does not answer pings."""

    dependency = "redis"

    async def ping(self) -> bool:
        return False


async def _client(store: MemoryWindowStore, max_body: int = 8 * 1024 * 1024) -> httpx.AsyncClient:
    app = create_app(ServerSettings(max_body_bytes=max_body), LogicCore(LOGIC, store))
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://logic")


@pytest.fixture
async def client() -> AsyncIterator[httpx.AsyncClient]:
    async with await _client(MemoryWindowStore(), max_body=4096) as c:
        yield c


async def test_update_and_idempotent_retry(client: httpx.AsyncClient) -> None:
    r = await client.post(f"{BASE}/steps", json=_step(1))
    assert r.status_code == 200
    body = r.json()
    assert body["replayed"] is False and body["degraded"] is False
    decision = body["decision"]
    # stop_for_red allows stop or decelerate: the fallback takes the one closest to the proposed fast driving.
    assert decision["violation"] and decision["action"]["longitudinal"] == "decelerate"
    assert decision["violated"][0]["constraint"] == "stop_for_red"
    retry = await client.post(f"{BASE}/steps", json=_step(1))
    assert retry.status_code == 200
    assert retry.json() == {"decision": decision, "replayed": True, "degraded": False}


async def test_the_service_exposes_its_own_metrics(client: httpx.AsyncClient) -> None:
    await client.post(f"{BASE}/steps", json=_step(1))
    await client.post(f"{BASE}/steps", json=_step(1))  # a replay
    r = await client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    assert 'guardad_logic_decisions_total{outcome="violation"} 1.0' in r.text
    assert "guardad_logic_replays_total 1.0" in r.text


async def test_reused_seq_with_other_content_and_stale_seq_are_409(client: httpx.AsyncClient) -> None:
    assert (await client.post(f"{BASE}/steps", json=_step(2))).status_code == 200
    r = await client.post(f"{BASE}/steps", json=_step(2, environment={"traffic_light": "green"}))
    assert r.status_code == 409
    assert r.json() == {
        "error": "Conflict",
        "detail": "session 'car-1': seq 2 was already used for a different step",
    }
    r = await client.post(f"{BASE}/steps", json=_step(1))
    assert r.status_code == 409 and "older than" in r.json()["detail"]


async def test_window_reset_and_tenant_isolation(client: httpx.AsyncClient) -> None:
    for seq in (1, 2):
        assert (await client.post(f"{BASE}/steps", json=_step(seq), params={"order": 2})).status_code == 200
    r = await client.get(f"{BASE}/window")
    assert r.status_code == 200
    entries = r.json()["entries"]
    assert [e["seq"] for e in entries] == [1, 2]
    assert "stop_for_red" in entries[0]["z"] and entries[1]["decision"]["seq"] == 2
    other = await client.get("/v1/logic/other/sessions/car-1/window")
    assert other.status_code == 200 and other.json() == {"entries": []}
    assert (await client.post(f"{BASE}:reset")).json() == {"reset": True}
    assert (await client.post(f"{BASE}:reset")).json() == {"reset": False}
    assert (await client.get(f"{BASE}/window")).json() == {"entries": []}
    # After a reset the session starts again: seq 1 is accepted as new.
    r = await client.post(f"{BASE}/steps", json=_step(1))
    assert r.status_code == 200 and r.json()["replayed"] is False


async def test_bad_requests_are_400(client: httpx.AsyncClient) -> None:
    r = await client.post(f"{BASE}/steps", json={**_step(1), "session_id": "car-2"})
    assert r.status_code == 400 and r.json()["error"] == "InvalidInput"
    assert "does not match the path" in r.json()["detail"]
    r = await client.post(f"{BASE}/steps", json=_step(1, entities=[{"class": "truk", "region": "left"}]))
    assert r.status_code == 400 and r.json()["detail"][0]["loc"] == "entities.0.class"
    r = await client.post(f"{BASE}/steps", json=_step(-1))
    assert r.status_code == 400 and r.json()["detail"][0]["loc"] == "seq"
    r = await client.post(f"{BASE}/steps", json=_step(1), params={"order": 0})
    assert r.status_code == 400
    r = await client.post(f"{BASE}/steps", content=b"{not json", headers={"content-type": "application/json"})
    assert r.status_code == 400
    r = await client.post(f"{BASE}/steps", json=_step(1, query="x" * 5000))
    assert r.status_code == 413 and r.json()["error"] == "TooLarge"


async def test_health(client: httpx.AsyncClient) -> None:
    assert (await client.get("/health/live")).json() == {"status": "live"}
    r = await client.get("/health/ready")
    assert r.status_code == 200 and r.json() == {"status": "ready"}


async def test_deps_of_the_memory_store(client: httpx.AsyncClient) -> None:
    r = await client.get("/health/deps")
    assert r.status_code == 200 and r.json() == {"status": "ok", "dependencies": {}}


async def test_still_ready_when_the_store_is_unreachable_and_deps_say_so() -> None:
    async with await _client(UnreachableStore()) as client:
        assert (await client.get("/health/live")).status_code == 200
        # The logic answers without its store (degraded): that is no reason to leave the load balancer.
        r = await client.get("/health/ready")
        assert r.status_code == 200 and r.json() == {"status": "ready"}
        r = await client.get("/health/deps")
        assert r.status_code == 200
        assert r.json() == {"status": "degraded", "dependencies": {"redis": False}}
        metrics = (await client.get("/metrics")).text
        assert 'guardad_dependency_up{dependency="redis"} 0.0' in metrics
