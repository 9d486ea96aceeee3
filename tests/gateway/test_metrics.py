"""The gateway's metrics over both transports, one core behind a real uvicorn and a real grpc.aio server: the
same errors count the same in guardad_errors_total{transport,error} (the error table's reason), batch items
and stream steps included; guardad_build_info reports the server and rules version."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Any

import grpc
import grpc.aio
import httpx
import pytest
import uvicorn
from starlette.types import Message

from services.core.settings import ServerSettings
from services.core.version import SERVER_VERSION
from services.gateway.core import GatewayCore
from services.gateway.grpc_service import create_grpc_server
from services.gateway.rest import create_app
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc
from tests.gateway.conftest import KEYS, LOGIC, asgi_post, free_port, make_core
from tests.gateway.test_grpc_service import _step

RED = {
    "session_id": "car-1",
    "seq": 1,
    "timestamp": 0.1,
    "action": {"lateral": "straight", "longitudinal": "accelerate"},
    "environment": {"traffic_light": "red"},
}


@dataclass
class Both:
    core: GatewayCore
    http: httpx.AsyncClient
    stub: gateway_pb2_grpc.GuardAsyncStub


@pytest.fixture
async def both() -> AsyncIterator[Both]:
    core = make_core()
    port = free_port()
    rest = uvicorn.Server(
        uvicorn.Config(create_app(ServerSettings(), core), host="127.0.0.1", port=port, log_level="warning")
    )
    task = asyncio.create_task(rest.serve())
    grpc_server, grpc_port = create_grpc_server(core, "127.0.0.1:0")
    await grpc_server.start()
    while not rest.started:
        await asyncio.sleep(0.01)
    channel = grpc.aio.insecure_channel(f"127.0.0.1:{grpc_port}")
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}") as http:
            yield Both(core, http, gateway_pb2_grpc.GuardStub(channel))
    finally:
        await channel.close()
        await grpc_server.stop(0)
        rest.should_exit = True
        await task


def errors(core: GatewayCore) -> dict[tuple[str, str], float]:
    out: dict[tuple[str, str], float] = {}
    for family in core.metrics.registry.collect():
        if family.name == "guardad_errors":
            for s in family.samples:
                if s.name.endswith("_total"):
                    out[(s.labels["transport"], s.labels["error"])] = s.value
    return out


def key(tenant_key: str) -> dict[str, str]:
    return {"authorization": f"Bearer {tenant_key}"}


async def test_the_same_errors_count_the_same_over_rest_and_grpc(both: Both) -> None:
    http, stub = both.http, both.stub

    async def grpc_fails(call: Any) -> grpc.StatusCode:
        with pytest.raises(grpc.aio.AioRpcError) as info:
            await call
        return info.value.code()

    # No key, an unknown key, a malformed step, a stale seq: once over each transport.
    assert (await http.post("/v1/guard/check", json=RED)).status_code == 401
    assert await grpc_fails(stub.Check(_step(1))) == grpc.StatusCode.UNAUTHENTICATED
    assert (await http.post("/v1/guard/check", json=RED, headers=key("nope"))).status_code == 403
    assert await grpc_fails(stub.Check(_step(1), metadata=(("authorization", "Bearer nope"),))) == (
        grpc.StatusCode.PERMISSION_DENIED
    )
    acme = key(KEYS["acme"])
    meta = tuple(acme.items())
    assert (await http.post("/v1/guard/check", json={"seq": 1}, headers=acme)).status_code == 400
    assert await grpc_fails(stub.Check(gateway_pb2.CheckRequest(), metadata=meta)) == (
        grpc.StatusCode.INVALID_ARGUMENT
    )
    assert (await http.post("/v1/guard/check", json={**RED, "seq": 2}, headers=acme)).status_code == 200
    stale = {**RED, "environment": {"traffic_light": "green"}}
    assert (await http.post("/v1/guard/check", json=stale, headers=acme)).status_code == 409
    await stub.Check(_step(2, session="car-2"), metadata=meta)
    assert await grpc_fails(stub.Check(_step(1, "green", session="car-2"), metadata=meta)) == (
        grpc.StatusCode.FAILED_PRECONDITION
    )
    # A batch's failed step counts under its transport; so does the step that ends a stream.
    batch = {"steps": [{**RED, "session_id": "car-3", "seq": 1}, {**stale, "session_id": "car-1"}]}
    assert (await http.post("/v1/guard/check:batch", json=batch, headers=acme)).status_code == 200
    items = await stub.CheckBatch(
        gateway_pb2.CheckBatchRequest(steps=[_step(1, session="car-4"), _step(1, "green", session="car-2")]),
        metadata=meta,
    )
    assert [bool(i.error) for i in items.results] == [False, True]

    async def steps() -> AsyncIterator[gateway_pb2.CheckRequest]:
        yield _step(1, "green", session="car-2")

    with pytest.raises(grpc.aio.AioRpcError):
        _ = [r async for r in stub.StreamSession(steps(), metadata=meta)]

    counted = errors(both.core)
    assert counted == {
        ("rest", "UNAUTHENTICATED"): 1,
        ("grpc", "UNAUTHENTICATED"): 1,
        ("rest", "FORBIDDEN"): 1,
        ("grpc", "FORBIDDEN"): 1,
        ("rest", "INVALID_INPUT"): 1,
        ("grpc", "INVALID_INPUT"): 1,
        ("rest", "CONFLICT"): 2,  # the stale step and the batch's
        ("grpc", "CONFLICT"): 3,  # the stale step, the batch's and the stream's
    }
    # An unknown route counts as what it is, over REST.
    assert (await http.get("/v1/nothing")).status_code == 404
    assert errors(both.core)[("rest", "NOT_FOUND")] == 1


async def test_build_info_reports_the_server_and_rules_version(both: Both) -> None:
    text = (await both.http.get("/metrics")).text
    line = f'guardad_build_info{{rules_version="{LOGIC.rules.version}",version="{SERVER_VERSION}"}} 1.0'
    assert line in text


@pytest.mark.parametrize(
    ("body", "status", "reason"), [(b'{"seq": 1}', 400, "INVALID_INPUT"), (None, 200, None)]
)
async def test_a_request_is_counted_before_its_response_starts(
    body: bytes | None, status: int, reason: str | None
) -> None:
    """A client that has its answer finds it in /metrics, also on another worker that it scrapes at once."""
    core = make_core()
    registry = core.metrics.registry
    seen_at_start: dict[str, float | None] = {}

    def at_start(message: Message) -> None:
        if message["type"] == "http.response.start":
            labels = {"transport": "rest", "method": "/v1/guard/check", "status": str(status)}
            seen_at_start["requests"] = registry.get_sample_value("guardad_request_seconds_count", labels)
            seen_at_start["errors"] = registry.get_sample_value(
                "guardad_errors_total", {"transport": "rest", "error": reason or "INVALID_INPUT"}
            )

    headers = [(b"authorization", f"Bearer {KEYS['acme']}".encode()), (b"content-type", b"application/json")]
    try:
        sent = await asgi_post(
            create_app(ServerSettings(), core), [body or json.dumps(RED).encode()], headers, at_start
        )
    finally:
        await core.close()
    assert sent[0]["status"] == status
    assert seen_at_start["requests"] == 1
    assert seen_at_start["errors"] == (1 if reason else None)
