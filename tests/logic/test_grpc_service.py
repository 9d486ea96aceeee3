"""The logic service's gRPC API: a real grpc.aio server on a free port and a real channel."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass

import grpc
import grpc.aio
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from services.core.domain import Step
from services.core.wire import step_to_proto
from services.logic.core import LogicCore, LogicResult
from services.logic.engine import SafetyLogic
from services.logic.grpc_service import SERVICE_NAME, create_grpc_server
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore
from services.proto_gen.guardad.v1 import logic_pb2, logic_pb2_grpc

LOGIC = SafetyLogic.from_settings(LogicSettings())


def _step(seq: int, light: str = "red") -> Step:
    return Step.model_validate(
        {
            "session_id": "car-1",
            "seq": seq,
            "timestamp": seq * 0.5,
            "action": {"lateral": "straight", "longitudinal": "accelerate"},
            "environment": {"traffic_light": light},
        }
    )


def _update(seq: int, light: str = "red", tenant: str = "acme") -> logic_pb2.UpdateRequest:
    return logic_pb2.UpdateRequest(tenant=tenant, step=step_to_proto(_step(seq, light)))


@dataclass
class Served:
    channel: grpc.aio.Channel
    stub: logic_pb2_grpc.LogicAsyncStub


@asynccontextmanager
async def _serve(core: LogicCore) -> AsyncIterator[Served]:
    server, port = create_grpc_server(core, "127.0.0.1:0")
    assert port > 0
    await server.start()
    channel = grpc.aio.insecure_channel(f"127.0.0.1:{port}")
    try:
        yield Served(channel, logic_pb2_grpc.LogicStub(channel))
    finally:
        await channel.close()
        await server.stop(None)
        await core.close()


@pytest.fixture
async def served() -> AsyncIterator[Served]:
    async with _serve(LogicCore(LOGIC, MemoryWindowStore())) as s:
        yield s


async def test_update_retry_window_reset(served: Served) -> None:
    stub = served.stub
    first = await stub.Update(_update(1))
    assert not first.replayed and not first.degraded
    # stop_for_red allows stop or decelerate: the fallback takes the one closest to the proposed "accelerate".
    assert first.decision.violation and first.decision.action.longitudinal == "decelerate"
    assert first.decision.violated[0].constraint == "stop_for_red"
    retry = await stub.Update(_update(1))
    assert retry.replayed and retry.decision == first.decision
    await stub.Update(_update(2))
    window = await stub.GetWindow(logic_pb2.GetWindowRequest(tenant="acme", session_id="car-1"))
    assert [e.seq for e in window.entries] == [1, 2]
    assert "stop_for_red" in window.entries[0].z and window.entries[0].decision == first.decision
    other = await stub.GetWindow(logic_pb2.GetWindowRequest(tenant="other", session_id="car-1"))
    assert list(other.entries) == []
    reset = await stub.Reset(logic_pb2.ResetRequest(tenant="acme", session_id="car-1"))
    assert reset.reset
    again = await stub.Reset(logic_pb2.ResetRequest(tenant="acme", session_id="car-1"))
    assert not again.reset
    window = await stub.GetWindow(logic_pb2.GetWindowRequest(tenant="acme", session_id="car-1"))
    assert list(window.entries) == []


async def test_invalid_argument_with_a_readable_message(served: Served) -> None:
    bad = _update(1)
    bad.step.entities.add(cls="truk", region="left")
    with pytest.raises(grpc.aio.AioRpcError) as err:
        await served.stub.Update(bad)
    assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
    assert "step.entities.0.class: Input should be 'car'" in (err.value.details() or "")
    for request, message in [
        (logic_pb2.UpdateRequest(tenant="acme"), "step is required"),
        (_update(1, tenant=""), "tenant is required"),
        (logic_pb2.UpdateRequest(tenant="acme", step=step_to_proto(_step(1)), order=0), "order must be"),
    ]:
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await served.stub.Update(request)
        assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
        assert message in (err.value.details() or "")
    with pytest.raises(grpc.aio.AioRpcError) as err:
        await served.stub.Reset(logic_pb2.ResetRequest(tenant="acme"))
    assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
    assert err.value.details() == "session_id is required"


async def test_reused_seq_is_failed_precondition(served: Served) -> None:
    await served.stub.Update(_update(1))
    with pytest.raises(grpc.aio.AioRpcError) as err:
        await served.stub.Update(_update(1, light="green"))
    assert err.value.code() is grpc.StatusCode.FAILED_PRECONDITION
    assert err.value.details() == "session 'car-1': seq 1 was already used for a different step"


async def test_health_and_reflection(served: Served) -> None:
    health = health_pb2_grpc.HealthStub(served.channel)
    for service in ("", SERVICE_NAME):
        r = await health.Check(health_pb2.HealthCheckRequest(service=service))
        assert r.status == health_pb2.HealthCheckResponse.SERVING
    reflect = reflection_pb2_grpc.ServerReflectionStub(served.channel)
    call = reflect.ServerReflectionInfo(iter([reflection_pb2.ServerReflectionRequest(list_services="")]))
    names = [s.name async for r in call for s in r.list_services_response.service]
    assert SERVICE_NAME == "guardad.v1.Logic"
    assert {SERVICE_NAME, "grpc.health.v1.Health", "grpc.reflection.v1alpha.ServerReflection"} <= set(names)


class UnreachableStore(MemoryWindowStore):
    dependency = "redis"

    async def ping(self) -> bool:
        return False


async def test_serving_when_the_store_is_unreachable() -> None:
    """Health is readiness: without its store the logic still answers (degraded), so it stays SERVING."""
    async with _serve(LogicCore(LOGIC, UnreachableStore())) as served:
        r = await health_pb2_grpc.HealthStub(served.channel).Check(health_pb2.HealthCheckRequest())
        assert r.status == health_pb2.HealthCheckResponse.SERVING


class BrokenCore(LogicCore):
    async def update(self, tenant: str, step: Step, *, order: int | None = None) -> LogicResult:
        raise RuntimeError("secret internals")


async def test_unexpected_errors_are_internal_without_details() -> None:
    async with _serve(BrokenCore(LOGIC, MemoryWindowStore())) as served:
        with pytest.raises(grpc.aio.AioRpcError) as err:
            await served.stub.Update(_update(1))
        assert err.value.code() is grpc.StatusCode.INTERNAL
        assert err.value.details() == "internal error"
