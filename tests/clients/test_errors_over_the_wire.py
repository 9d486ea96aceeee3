"""Errors over the wire, against real servers on free ports: the gateway's gRPC status details (ErrorInfo,
BadRequest, RetryInfo), what the Python client makes of them, how often it sends a step (counted on the
server), and the REST answers, which stay as they were."""

from __future__ import annotations

import asyncio
import time
from collections import Counter
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import grpc
import grpc.aio
import httpx
import pytest
from google.rpc import error_details_pb2
from starlette.types import ASGIApp, Receive, Scope, Send

from guardad_client import AsyncGuardClient, GuardClient
from services.core.domain import Step
from services.core.error_details import rich_status
from services.core.errors import InvalidInput, RateLimited, TooLarge
from services.core.grpc_errors import build_grpc_server
from services.core.settings import ServerSettings
from services.core.wire import step_to_proto
from services.gateway.core import GatewayCore
from services.gateway.grpc_service import SERVICE_NAME, GuardServicer
from services.gateway.rest import create_app
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc
from tests.asgi import serving
from tests.gateway.conftest import KEYS, make_core
from tests.grpc_calls import Calls

META = (("authorization", f"Bearer {KEYS['acme']}"),)


def _step(seq: int, entities: int = 0, cls: str = "car", session: str = "w1") -> dict[str, Any]:
    return {
        "session_id": session,
        "seq": seq,
        "timestamp": seq * 0.1,
        "action": {"lateral": "straight", "longitudinal": "keep"},
        "entities": [{"class": cls, "region": "front_center"} for _ in range(entities)],
    }


TOO_LARGE = _step(1, entities=9)  # the test logic allows 8 entities per step


@asynccontextmanager
async def _guard(core: GatewayCore) -> AsyncIterator[tuple[str, Calls]]:
    calls = Calls()

    def register(server: grpc.aio.Server) -> None:
        gateway_pb2_grpc.add_GuardServicer_to_server(GuardServicer(core), server)

    server, port = build_grpc_server(
        "127.0.0.1:0", register, [SERVICE_NAME], core.ready, interceptors=[calls]
    )
    await server.start()
    try:
        yield f"127.0.0.1:{port}", calls
    finally:
        await server.stop(None)


def _request(step: dict[str, Any]) -> gateway_pb2.CheckRequest:
    return gateway_pb2.CheckRequest(step=step_to_proto(Step.model_validate(step)))


async def _raw_error(target: str, request: gateway_pb2.CheckRequest) -> grpc.aio.AioRpcError:
    """The status of one Check sent with a bare stub (no client logic between)."""
    async with grpc.aio.insecure_channel(target) as channel:
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await gateway_pb2_grpc.GuardStub(channel).Check(request, metadata=META)
    return err.value


def _details(err: grpc.aio.AioRpcError) -> dict[str, Any]:
    status = rich_status(err)
    assert status is not None, "no google.rpc.Status details"
    found: dict[str, Any] = {}
    for kind in (error_details_pb2.ErrorInfo, error_details_pb2.BadRequest, error_details_pb2.RetryInfo):
        for detail in status.details:
            message = kind()
            if detail.Unpack(message):
                found[kind.__name__] = message
    return found


async def test_a_too_large_step_is_out_of_range_with_its_reason_and_sent_once() -> None:
    async with _guard(make_core()) as (target, calls):
        err = await _raw_error(target, _request(TOO_LARGE))
        assert err.code() is grpc.StatusCode.OUT_OF_RANGE
        assert err.details() == "9 entities in one step; the limit is 8"
        info = _details(err)["ErrorInfo"]
        assert (info.reason, info.domain, dict(info.metadata)) == (
            "TOO_LARGE",
            "guardad",
            {"error": "TooLarge"},
        )
        calls.count.clear()

        async with AsyncGuardClient(
            transport="grpc", grpc_target=target, api_key=KEYS["acme"], retries=3, backoff_s=0.01
        ) as guard:
            with pytest.raises(TooLarge, match="9 entities in one step"):
                await guard.check(TOO_LARGE)
        assert calls.count["Check"] == 1

        def sync() -> None:
            with GuardClient(
                transport="grpc", grpc_target=target, api_key=KEYS["acme"], retries=3, backoff_s=0.01
            ) as guard:
                with pytest.raises(TooLarge, match="9 entities in one step"):
                    guard.check(TOO_LARGE)

        await asyncio.to_thread(sync)
        assert calls.count["Check"] == 2


async def test_a_too_large_batch_is_sent_once() -> None:
    core = make_core(max_batch_steps=2)
    async with _guard(core) as (target, calls):
        # The client has no gRPC batch call: its retry loop (_call) around a batch sent on its channel.
        async with AsyncGuardClient(
            transport="grpc", grpc_target=target, api_key=KEYS["acme"], retries=3, backoff_s=0.01
        ) as guard:
            stub = guard._stub()
            batch = gateway_pb2.CheckBatchRequest(steps=[_request(_step(i)) for i in (1, 2, 3)])
            with pytest.raises(TooLarge, match="3 steps in one batch"):
                await guard._call(lambda: stub.CheckBatch(batch, metadata=META))
    assert calls.count["CheckBatch"] == 1


async def test_a_bare_resource_exhausted_is_too_large_and_not_retried() -> None:
    """gRPC's own message-size limit answers RESOURCE_EXHAUSTED with no details: the client reads it as
    TooLarge and does not re-send it (an old server's rate limit reads the same; not retrying it is safe)."""
    core = make_core()
    sent = Counter[bytes]()

    class CountingClient(grpc.aio.UnaryUnaryClientInterceptor):
        async def intercept_unary_unary(self, continuation: Any, details: Any, request: Any) -> Any:
            sent[details.method] += 1
            return await continuation(details, request)

    def register(server: grpc.aio.Server) -> None:
        gateway_pb2_grpc.add_GuardServicer_to_server(GuardServicer(core), server)

    server, port = build_grpc_server(
        "127.0.0.1:0", register, [SERVICE_NAME], core.ready, max_message_bytes=1024
    )
    await server.start()
    try:
        async with AsyncGuardClient(
            transport="grpc", grpc_target=f"127.0.0.1:{port}", api_key=KEYS["acme"], retries=3, backoff_s=0.01
        ) as guard:
            guard._channel = grpc.aio.insecure_channel(f"127.0.0.1:{port}", interceptors=[CountingClient()])
            with pytest.raises(TooLarge, match="RESOURCE_EXHAUSTED"):
                await guard.check(_step(1), frame=b"\xff\xd8" + b"\0" * 4096)
    finally:
        await server.stop(None)
    assert sent == {b"/guardad.v1.Guard/Check": 1}


async def test_a_rate_limited_step_carries_retry_info_and_is_retried_after_it() -> None:
    async with _guard(make_core(rate_limit_rps=1.0, rate_limit_burst=1)) as (target, calls):
        async with AsyncGuardClient(
            transport="grpc", grpc_target=target, api_key=KEYS["acme"], retries=0
        ) as guard:
            await guard.check(
                _step(1)
            )  # spends the one token; the next comes 1 s later (room for a loaded machine)
            err = await _raw_error(target, _request(_step(2)))
            assert err.code() is grpc.StatusCode.RESOURCE_EXHAUSTED
            found = _details(err)
            info = found["ErrorInfo"]
            assert (info.reason, info.domain, dict(info.metadata)) == (
                "RATE_LIMITED",
                "guardad",
                {"error": "RateLimited"},
            )
            delay = found["RetryInfo"].retry_delay.ToNanoseconds() / 1e9
            assert 0.0 < delay <= 1.0
            # Without retries the client reports it as RateLimited, with the server's wait.
            with pytest.raises(RateLimited, match="over its rate limit") as limited:
                await guard.check(_step(2))
            assert limited.value.retry_after_s is not None and 0.0 < limited.value.retry_after_s <= 1.0

        await asyncio.sleep(1.1)
        async with AsyncGuardClient(
            transport="grpc", grpc_target=target, api_key=KEYS["acme"], retries=2, backoff_s=0.001
        ) as guard:
            await guard.check(_step(2))  # the refilled token
            calls.count.clear()
            started = time.monotonic()
            decision = await guard.check(_step(3))  # limited for up to 1 s, then let through
            waited = time.monotonic() - started
        assert decision.action.longitudinal == "keep"
        # Sent twice, the second after the RetryInfo delay (the backoff alone would be under 2 ms).
        assert calls.count["Check"] == 2 and waited >= 0.2


async def test_a_wait_longer_than_the_timeout_is_not_slept_through() -> None:
    async with _guard(make_core(rate_limit_rps=0.01, rate_limit_burst=1)) as (target, calls):
        async with AsyncGuardClient(
            transport="grpc", grpc_target=target, api_key=KEYS["acme"], retries=3, timeout_s=1.0
        ) as guard:
            await guard.check(_step(1))
            with pytest.raises(RateLimited) as limited:
                await guard.check(_step(2))
    assert limited.value.retry_after_s is not None and limited.value.retry_after_s > 50
    assert calls.count["Check"] == 2  # the first step, and the limited one once


async def test_an_invalid_step_names_its_field_in_bad_request() -> None:
    message = step_to_proto(Step.model_validate(_step(1, entities=2)))
    message.entities[1].cls = "truk"  # the wire carries the class as a string; pydantic refuses it
    request = gateway_pb2.CheckRequest(step=message)
    async with _guard(make_core()) as (target, calls):
        err = await _raw_error(target, request)
        assert err.code() is grpc.StatusCode.INVALID_ARGUMENT
        found = _details(err)
        assert found["ErrorInfo"].reason == "INVALID_INPUT"
        violations = found["BadRequest"].field_violations
        assert [v.field for v in violations] == ["step.entities.1.class"]
        assert violations[0].description.startswith("Input should be")

        err = await _raw_error(target, gateway_pb2.CheckRequest())  # no step at all
        violations = _details(err)["BadRequest"].field_violations
        assert [(v.field, v.description) for v in violations] == [("step", "is required")]

        # The client validates steps itself, so the invalid one goes through its retry loop on its channel.
        calls.count.clear()
        async with AsyncGuardClient(
            transport="grpc", grpc_target=target, api_key=KEYS["acme"], retries=3
        ) as guard:
            stub = guard._stub()
            with pytest.raises(InvalidInput, match="step.entities.1.class") as invalid:
                await guard._call(lambda: stub.Check(request, metadata=META))
        assert [f.field for f in invalid.value.fields] == ["step.entities.1.class"]
        assert calls.count["Check"] == 1


# --- REST: the same statuses and bodies as before, plus Retry-After on 429 ------------------------------------
class CountRequests:
    def __init__(self, app: ASGIApp) -> None:
        self.app, self.count = app, Counter[str]()

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            self.count[scope["path"]] += 1
        await self.app(scope, receive, send)


@asynccontextmanager
async def _rest(core: GatewayCore) -> AsyncIterator[tuple[str, CountRequests]]:
    app = CountRequests(create_app(ServerSettings(), core))
    async with serving(app) as url:
        yield url, app


async def test_rest_answers_are_unchanged_and_the_client_reads_them() -> None:
    async with _rest(make_core(rate_limit_rps=0.01, rate_limit_burst=2)) as (url, app):
        headers = {"authorization": f"Bearer {KEYS['acme']}"}
        async with httpx.AsyncClient(base_url=url, headers=headers) as http:
            r = await http.post("/v1/guard/check", json=TOO_LARGE)
            assert r.status_code == 413
            assert r.json() == {"error": "TooLarge", "detail": "9 entities in one step; the limit is 8"}
            assert "retry-after" not in r.headers
            r = await http.post("/v1/guard/check", json=_step(1))  # the too-large step spent a token
            assert r.status_code == 200
            r = await http.post("/v1/guard/check", json=_step(2))
            assert r.status_code == 429 and r.json()["error"] == "RateLimited"
            assert r.json()["detail"].startswith("tenant 'acme' is over its rate limit of 0.01/s; retry in")
            assert int(r.headers["retry-after"]) >= 90  # whole seconds, rounded up
            r = await http.post("/v1/guard/check", json={"session_id": "x"})
            assert r.status_code == 400 and r.json()["error"] == "InvalidInput"
            assert {"loc": "seq", "msg": "Field required"} in r.json()["detail"]
        app.count.clear()
        async with AsyncGuardClient(url, api_key=KEYS["rival"], retries=3, backoff_s=0.01) as guard:
            with pytest.raises(TooLarge, match="HTTP 413: 9 entities"):
                await guard.check(TOO_LARGE)
            assert app.count["/v1/guard/check"] == 1
            await guard.check(_step(1, session="r"))  # the too-large step spent the first token
            with pytest.raises(RateLimited) as limited:  # asks for ~100 s: not slept through
                await guard.check(_step(2, session="r"))
            assert limited.value.retry_after_s is not None and limited.value.retry_after_s >= 90
            assert app.count["/v1/guard/check"] == 3
