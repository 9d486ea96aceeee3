"""The gateway's remote logic client (and the retry helper the perception client shares) against real grpc.aio
servers on free ports: errors come back as the table's classes, read from the status details; only the
table's retryable ones are retried, after the server's RetryInfo; a too-large step is sent once."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import grpc
import grpc.aio
import pytest

from services.core.domain import Step
from services.core.errors import InvalidInput, NotReady, RateLimited, TooLarge
from services.core.grpc_errors import build_grpc_server
from services.logic.client import GrpcLogicClient
from services.logic.core import LogicCore, LogicResult
from services.logic.engine import SafetyLogic
from services.logic.grpc_service import SERVICE_NAME, LogicServicer
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore
from services.proto_gen.guardad.v1 import logic_pb2_grpc
from tests.grpc_calls import Calls

LOGIC = SafetyLogic.from_settings(LogicSettings(max_entities=2))


def _step(seq: int, entities: int = 0) -> Step:
    return Step.model_validate(
        {
            "session_id": "car-1",
            "seq": seq,
            "timestamp": seq * 0.5,
            "action": {"lateral": "straight", "longitudinal": "keep"},
            "entities": [{"class": "car", "region": "left"} for _ in range(entities)],
        }
    )


class LimitedOnce(LogicCore):
    """A logic core that answers its first update with a rate limit (the real one has none)."""

    limited = False

    async def update(self, tenant: str, step: Step, *, order: int | None = None) -> LogicResult:
        if not self.limited:
            self.limited = True
            raise RateLimited("busy", retry_after_s=0.3)
        return await super().update(tenant, step, order=order)


@asynccontextmanager
async def _serve(core: LogicCore) -> AsyncIterator[tuple[GrpcLogicClient, Calls]]:
    # The logic service's server (as create_grpc_server builds it), with a call counter outermost.
    calls = Calls()

    def register(s: grpc.aio.Server) -> None:
        logic_pb2_grpc.add_LogicServicer_to_server(LogicServicer(core), s)

    server, port = build_grpc_server(
        "127.0.0.1:0", register, [SERVICE_NAME], core.ready, interceptors=[calls]
    )
    await server.start()
    client = GrpcLogicClient(f"127.0.0.1:{port}", timeout_s=2.0)
    try:
        yield client, calls
    finally:
        await client.close()
        await server.stop(None)
        await core.close()


async def test_a_too_large_step_is_too_large_and_sent_once() -> None:
    async with _serve(LogicCore(LOGIC, MemoryWindowStore())) as (client, calls):
        with pytest.raises(TooLarge, match="3 entities in one step; the limit is 2"):
            await client.update("acme", _step(1, entities=3))
        assert calls.count["Update"] == 1
        result = await client.update("acme", _step(1, entities=2))
        assert not result.decision.violation


async def test_an_invalid_request_names_its_field() -> None:
    async with _serve(LogicCore(LOGIC, MemoryWindowStore())) as (client, calls):
        with pytest.raises(InvalidInput, match="tenant is required") as err:
            await client.update("", _step(1))
        assert [(f.field, f.description) for f in err.value.fields] == [("tenant", "is required")]
        assert calls.count["Update"] == 1


async def test_a_rate_limit_is_retried_once_after_its_retry_info() -> None:
    async with _serve(LimitedOnce(LOGIC, MemoryWindowStore())) as (client, calls):
        started = time.monotonic()
        result = await client.update("acme", _step(1))
        waited = time.monotonic() - started
        assert not result.decision.violation
        assert calls.count["Update"] == 2 and waited >= 0.3


async def test_an_unreachable_service_is_not_ready() -> None:
    client = GrpcLogicClient("127.0.0.1:9", timeout_s=0.5)
    try:
        with pytest.raises(NotReady, match="the logic service is unavailable"):
            await client.update("acme", _step(1))
    finally:
        await client.close()


async def test_an_old_servers_bare_resource_exhausted_is_not_retried() -> None:
    """A status without details (an old server, a proxy) falls back to its code: RESOURCE_EXHAUSTED reads as
    TooLarge, which is not retried."""
    calls = Counter[str]()

    async def update(request: bytes, context: grpc.aio.ServicerContext[bytes, bytes]) -> bytes:
        calls["Update"] += 1
        await context.abort(grpc.StatusCode.RESOURCE_EXHAUSTED, "3 entities in one step; the limit is 2")
        raise AssertionError("unreachable")

    handler = grpc.method_handlers_generic_handler(
        "guardad.v1.Logic", {"Update": grpc.unary_unary_rpc_method_handler(update)}
    )
    server = grpc.aio.server()
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    client = GrpcLogicClient(f"127.0.0.1:{port}", timeout_s=2.0)
    try:
        with pytest.raises(TooLarge, match="3 entities"):
            await client.update("acme", _step(1))
    finally:
        await client.close()
        await server.stop(None)
    assert calls["Update"] == 1
