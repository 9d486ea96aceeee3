"""The gateway's gRPC API against a real grpc.aio server on a free port: unary, batch, reset, the stream."""

from __future__ import annotations

from collections.abc import AsyncIterator

import grpc
import grpc.aio
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from services.core.domain import Step
from services.core.version import SERVER_VERSION
from services.core.wire import step_to_proto
from services.gateway.grpc_service import create_grpc_server
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc
from tests.gateway.conftest import KEYS, LOGIC, make_core


def _step(seq: int, light: str = "red", session: str = "car-1") -> gateway_pb2.CheckRequest:
    step = Step.model_validate(
        {
            "session_id": session,
            "seq": seq,
            "timestamp": seq * 0.1,
            "action": {"lateral": "straight", "longitudinal": "accelerate"},
            "environment": {"traffic_light": light},
        }
    )
    return gateway_pb2.CheckRequest(step=step_to_proto(step))


META = (("authorization", f"Bearer {KEYS['acme']}"),)


@pytest.fixture
async def channel() -> AsyncIterator[grpc.aio.Channel]:
    server, port = create_grpc_server(make_core(), "127.0.0.1:0")
    await server.start()
    ch = grpc.aio.insecure_channel(f"127.0.0.1:{port}")
    try:
        yield ch
    finally:
        await ch.close()
        await server.stop(None)


async def test_decisions_carry_the_rules_and_server_version(channel: grpc.aio.Channel) -> None:
    stub = gateway_pb2_grpc.GuardStub(channel)
    r = await stub.Check(_step(1), metadata=META)
    assert r.decision.violation
    assert r.decision.rules_version == LOGIC.rules.version and len(r.decision.rules_version) == 16
    assert r.decision.server_version == SERVER_VERSION


async def test_check_batch_reset(channel: grpc.aio.Channel) -> None:
    stub = gateway_pb2_grpc.GuardStub(channel)
    r = await stub.Check(_step(1), metadata=META)
    # stop_for_red allows stop or decelerate: the fallback is the one closest to the proposed "accelerate"
    assert r.decision.violation and r.decision.action.longitudinal == "decelerate" and len(r.trace_id) == 32
    assert [v.constraint for v in r.decision.violated] == ["stop_for_red"]
    batch = await stub.CheckBatch(
        gateway_pb2.CheckBatchRequest(steps=[_step(2, "green"), _step(1, "green")]), metadata=META
    )
    assert not batch.results[0].response.decision.violation
    assert batch.results[1].status == 409 and batch.results[1].error == "Conflict"
    assert (await stub.ResetSession(gateway_pb2.ResetSessionRequest(session_id="car-1"), metadata=META)).reset


async def test_errors_map_to_status_codes(channel: grpc.aio.Channel) -> None:
    stub = gateway_pb2_grpc.GuardStub(channel)
    with pytest.raises(grpc.aio.AioRpcError) as info:
        await stub.Check(_step(1))
    assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
    with pytest.raises(grpc.aio.AioRpcError) as info:
        await stub.Check(_step(1), metadata=(("authorization", "Bearer wrong"),))
    assert info.value.code() == grpc.StatusCode.PERMISSION_DENIED
    with pytest.raises(grpc.aio.AioRpcError) as info:
        await stub.Check(gateway_pb2.CheckRequest(), metadata=META)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "step is required" in (
        info.value.details() or ""
    )
    bad = _step(1)
    bad.step.entities.add(cls="unicorn")
    with pytest.raises(grpc.aio.AioRpcError) as info:
        await stub.Check(bad, metadata=META)
    assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT and "class" in (info.value.details() or "")


async def test_stream_answers_in_order_and_ends_on_the_first_error(channel: grpc.aio.Channel) -> None:
    stub = gateway_pb2_grpc.GuardStub(channel)

    async def steps() -> AsyncIterator[gateway_pb2.CheckRequest]:
        for seq, light in ((1, "red"), (2, "red"), (3, "green"), (4, "green")):
            yield _step(seq, light, session="stream")

    got = [r async for r in stub.StreamSession(steps(), metadata=META)]
    assert [r.decision.seq for r in got] == [1, 2, 3, 4]
    assert [r.decision.violation for r in got] == [True, True, False, False]

    async def stale() -> AsyncIterator[gateway_pb2.CheckRequest]:
        yield _step(5, "green", session="stream")
        yield _step(0, "red", session="stream")  # older than the window's first seq
        yield _step(6, "green", session="stream")

    call = stub.StreamSession(stale(), metadata=META)
    seen = []
    with pytest.raises(grpc.aio.AioRpcError) as info:
        async for r in call:
            seen.append(r.decision.seq)
    assert seen == [5] and info.value.code() == grpc.StatusCode.FAILED_PRECONDITION


async def test_calls_are_measured_by_method_and_status() -> None:
    core = make_core()
    server, port = create_grpc_server(core, "127.0.0.1:0")
    await server.start()
    try:
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as ch:
            stub = gateway_pb2_grpc.GuardStub(ch)
            await stub.Check(_step(1), metadata=META)
            with pytest.raises(grpc.aio.AioRpcError):
                await stub.Check(_step(1))
    finally:
        await server.stop(None)
    samples = {
        (s.labels["method"], s.labels["status"]): s.value
        for metric in core.metrics.registry.collect()
        if metric.name == "guardad_request_seconds"
        for s in metric.samples
        if s.name.endswith("_count")
    }
    assert samples[("Check", "OK")] == 1.0 and samples[("Check", "UNAUTHENTICATED")] == 1.0


async def test_health_serving(channel: grpc.aio.Channel) -> None:
    health = health_pb2_grpc.HealthStub(channel)
    r = await health.Check(health_pb2.HealthCheckRequest(service="guardad.v1.Guard"))
    assert r.status == health_pb2.HealthCheckResponse.SERVING
