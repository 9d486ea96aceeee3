"""The hot route (``POST /v1/guard/check`` answered before FastAPI) against FastAPI's own route for the same
path: the same requests get the same status, headers and body (a decision's trace id and timings aside)."""

from __future__ import annotations

import base64
import json
from typing import Any

import httpx
import pytest

from services.core.settings import ServerSettings
from services.gateway import rest_hot
from services.gateway.rest import create_app
from services.gateway.rest_edge import GatewayEdge
from services.gateway.rest_hot import parse_check
from tests.gateway.conftest import asgi_post, auth, make_core

STEP: dict[str, Any] = {
    "session_id": "car-1",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"lateral": "straight", "longitudinal": "accelerate"},
    "environment": {"traffic_light": "red"},
    "entities": [{"id": "p", "class": "pedestrian", "position": [12.0, 0.5], "velocity": [0.0, -1.0]}],
}
JSON = {"content-type": "application/json"}
LIMIT = 4096

# (name, body, headers): each is sent, in this order, to a fresh gateway of each kind.
REQUESTS: list[tuple[str, bytes, dict[str, str]]] = [
    ("decided", json.dumps(STEP).encode(), auth("acme") | JSON),
    (
        "charset",
        json.dumps(STEP | {"seq": 2}).encode(),
        auth("acme") | {"content-type": "application/json; charset=utf-8"},
    ),
    ("replayed retry", json.dumps(STEP | {"seq": 2}).encode(), auth("acme") | JSON),
    ("stale seq", json.dumps(STEP | {"seq": 1, "timestamp": 0.5}).encode(), auth("acme") | JSON),
    ("not json", b"{not json", auth("acme") | JSON),
    ("empty body", b"", auth("acme") | JSON),
    ("a list", b"[]", auth("acme") | JSON),
    ("bad field", json.dumps(STEP | {"seq": -1}).encode(), auth("acme") | JSON),
    ("unknown field", json.dumps(STEP | {"nope": 1}).encode(), auth("acme") | JSON),
    ("bad enum", json.dumps(STEP | {"environment": {"traffic_light": "blue"}}).encode(), auth("acme") | JSON),
    ("no key", json.dumps(STEP | {"seq": 3}).encode(), JSON),
    ("unknown key", json.dumps(STEP | {"seq": 3}).encode(), {"authorization": "Bearer nope"} | JSON),
    ("not bearer", json.dumps(STEP | {"seq": 3}).encode(), {"authorization": "Basic abc"} | JSON),
    ("bad key and bad body", b"{", {"authorization": "Bearer nope"} | JSON),
    ("text/plain", json.dumps(STEP | {"seq": 3}).encode(), auth("acme") | {"content-type": "text/plain"}),
    ("+json", json.dumps(STEP | {"seq": 4}).encode(), auth("acme") | {"content-type": "application/x+json"}),
    ("no content type", json.dumps(STEP | {"seq": 5}).encode(), auth("acme")),
    ("bad base64", json.dumps(STEP | {"seq": 6, "frame": {"jpeg_b64": "%%%"}}).encode(), auth("acme") | JSON),
    (
        "a frame without perception",
        json.dumps(
            STEP | {"seq": 7, "entities": [], "frame": {"jpeg_b64": base64.b64encode(b"\xff\xd8").decode()}}
        ).encode(),
        auth("acme") | JSON,
    ),
    (
        "order over the window",
        json.dumps(STEP | {"seq": 8, "options": {"n": 60}}).encode(),
        auth("acme") | JSON,
    ),
    (
        "too many entities",
        json.dumps(STEP | {"seq": 9, "entities": [STEP["entities"][0]] * 9}).encode(),
        auth("acme") | JSON,
    ),
    ("over the size limit", b"{" + b" " * LIMIT + b"}", auth("acme") | JSON),
]


def _app(*, hot: bool, burst: int = 1000) -> Any:
    core = make_core(rate_limit_rps=0.001, rate_limit_burst=burst)
    return create_app(ServerSettings(max_body_bytes=LIMIT), core, hot_route=hot)


def _comparable(response: httpx.Response) -> tuple[int, dict[str, str], Any]:
    headers = {k: v for k, v in response.headers.items() if k != "content-length"}
    try:
        body: Any = response.json()
    except ValueError:
        return response.status_code, headers, response.text
    if isinstance(body, dict) and "trace_id" in body:  # a decision: its id and timings are its own
        body = {k: v for k, v in body.items() if k not in ("trace_id", "latency_ms")}
    return response.status_code, headers, body


async def _answers(
    app: Any, requests: list[tuple[str, bytes, dict[str, str]]] = REQUESTS
) -> list[tuple[str, tuple[int, dict[str, str], Any]]]:
    out = []
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://guard") as client:
        for name, body, headers in requests:
            out.append(
                (name, _comparable(await client.post("/v1/guard/check", content=body, headers=headers)))
            )
    return out


async def test_the_hot_route_answers_as_fastapis_route(monkeypatch: pytest.MonkeyPatch) -> None:
    parsed: list[bool] = []

    def spy(body: bytes) -> Any:
        request = parse_check(body)
        parsed.append(request is not None)
        return request

    monkeypatch.setattr(rest_hot, "parse_check", spy)
    hot = await _answers(_app(hot=True))
    taken = sum(parsed)
    plain = await _answers(_app(hot=False))
    # The hot route parsed every JSON body within the limit and decided the 11 well-formed ones; the rest
    # went on to FastAPI's route.
    assert (len(parsed), taken, sum(parsed)) == (18, 11, 11)
    for (name, got), (_, expected) in zip(hot, plain, strict=True):
        assert got == expected, name
    statuses = {name: answer[0] for name, answer in hot}
    # The cases are what they say (so the comparison above compares something).
    assert statuses["decided"] == statuses["charset"] == statuses["replayed retry"] == 200
    assert statuses["stale seq"] == 409
    assert statuses["not json"] == statuses["bad field"] == statuses["bad base64"] == 400
    assert (statuses["no key"], statuses["unknown key"], statuses["over the size limit"]) == (401, 403, 413)
    assert statuses["bad key and bad body"] == 400  # the body is judged before the key, on both


async def test_a_rate_limited_step_is_answered_alike() -> None:
    steps = [(f"seq {i}", json.dumps(STEP | {"seq": i}).encode(), auth("acme") | JSON) for i in (1, 2)]
    hot, plain = (
        await _answers(_app(hot=True, burst=1), steps),
        await _answers(_app(hot=False, burst=1), steps),
    )
    assert hot[0] == plain[0]
    (status, headers, body), (_, plain_headers, plain_body) = hot[1][1], plain[1][1]
    assert status == 429 and body["error"] == plain_body["error"] == "RateLimited"
    assert headers == plain_headers and headers["retry-after"] == "1000"
    # The wait in the message is the clock's ("retry in 999.99 s"): the same up to it.
    assert body["detail"].partition("; retry in")[0] == plain_body["detail"].partition("; retry in")[0]


@pytest.mark.parametrize("hot", [True, False])
async def test_a_chunked_body_is_read_whole_and_limited(hot: bool) -> None:
    app = _app(hot=hot)
    headers = [(b"authorization", b"Bearer key-acme"), (b"content-type", b"application/json")]
    body = json.dumps(STEP).encode()
    third = len(body) // 3
    ok = await asgi_post(app, [body[:third], body[third : 2 * third], body[2 * third :]], headers)
    assert ok[0]["status"] == 200 and json.loads(ok[1]["body"])["seq"] == 1
    big = await asgi_post(app, [b"{" + b" " * (LIMIT // 2)] * 3, headers)
    assert big[0]["status"] == 413 and b"4096-byte limit" in big[-1]["body"]


async def test_the_hot_route_is_counted_under_its_route() -> None:
    app = _app(hot=True)
    assert any(m.cls is GatewayEdge for m in app.user_middleware)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://guard") as client:
        await client.post("/v1/guard/check", json=STEP, headers=auth("acme"))
        await client.post("/v1/guard/check", json=STEP | {"seq": 2})
        await client.post("/v1/guard/check", content=b"{", headers=auth("acme") | JSON)
        text = (await client.get("/metrics")).text
    for status in ("200", "401", "400"):
        line = f'guardad_request_seconds_count{{method="/v1/guard/check",status="{status}",transport="rest"}} 1.0'
        assert line in text
    assert 'guardad_errors_total{error="UNAUTHENTICATED",transport="rest"} 1.0' in text
