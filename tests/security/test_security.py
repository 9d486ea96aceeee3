"""Security checks the gateway tests do not already make: tenant isolation over gRPC (unary, stream) and in
batches (REST and gRPC); oversized bodies and frames refused before decoding (REST chunked bodies, base64
frames, gRPC messages); API keys (the gateway's and the model endpoint's) never in logs, errors or metrics."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator

import grpc
import grpc.aio
import httpx
import pytest

from services.core.domain import Step
from services.core.logs import JsonFormatter
from services.core.settings import ServerSettings
from services.core.wire import step_to_proto
from services.gateway.grpc_service import create_grpc_server
from services.gateway.rest import create_app
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc
from tests.faults.conftest import gateway
from tests.gateway.conftest import KEYS, auth, make_core
from tests.revision.fake_openai import FakeOpenAI


def _body(seq: int, light: str = "red", session: str = "car-1") -> dict[str, object]:
    return {
        "session_id": session,
        "seq": seq,
        "timestamp": seq * 0.1,
        "action": {"lateral": "straight", "longitudinal": "accelerate"},
        "environment": {"traffic_light": light},
    }


def _request(seq: int, light: str = "red", session: str = "car-1") -> gateway_pb2.CheckRequest:
    return gateway_pb2.CheckRequest(step=step_to_proto(Step.model_validate(_body(seq, light, session))))


def _meta(tenant: str) -> tuple[tuple[str, str], ...]:
    return (("authorization", f"Bearer {KEYS[tenant]}"),)


@pytest.fixture
async def stub() -> AsyncIterator[gateway_pb2_grpc.GuardAsyncStub]:
    server, port = create_grpc_server(make_core(), "127.0.0.1:0")
    await server.start()
    channel = grpc.aio.insecure_channel(f"127.0.0.1:{port}")
    try:
        yield gateway_pb2_grpc.GuardStub(channel)
    finally:
        await channel.close()
        await server.stop(None)


async def test_grpc_tenants_cannot_read_or_reset_each_others_sessions(
    stub: gateway_pb2_grpc.GuardAsyncStub,
) -> None:
    mine = await stub.Check(_request(1), metadata=_meta("acme"))
    assert mine.decision.violation
    # The rival's car-1 is its own session: seq 1 with other content is new there, not a conflict...
    theirs = await stub.Check(_request(1, "green"), metadata=_meta("rival"))
    assert not theirs.decision.violation
    # ... its reset forgets only its own window ...
    assert (
        await stub.ResetSession(gateway_pb2.ResetSessionRequest(session_id="car-1"), metadata=_meta("rival"))
    ).reset
    # ... and acme's window is intact: the identical retry replays acme's decision, other content conflicts.
    again = await stub.Check(_request(1), metadata=_meta("acme"))
    assert again.decision.violation and again.decision.action == mine.decision.action
    with pytest.raises(grpc.aio.AioRpcError) as err:
        await stub.Check(_request(1, "green"), metadata=_meta("acme"))
    assert err.value.code() is grpc.StatusCode.FAILED_PRECONDITION  # the 409 of REST
    # A stream acts as its caller's tenant too.
    call = stub.StreamSession(metadata=_meta("rival"))
    await call.write(_request(2, "green"))
    streamed = await call.read()
    await call.done_writing()
    assert isinstance(streamed, gateway_pb2.CheckResponse) and not streamed.decision.violation
    after = await stub.Check(_request(2, "green"), metadata=_meta("acme"))
    assert after.decision.seq == 2  # acme's seq 2 was still free: the rival's stream did not touch it


async def test_grpc_batches_act_as_their_callers_tenant(stub: gateway_pb2_grpc.GuardAsyncStub) -> None:
    await stub.Check(_request(1), metadata=_meta("acme"))
    batch = gateway_pb2.CheckBatchRequest(steps=[_request(1, "green"), _request(2, "green")])
    out = await stub.CheckBatch(batch, metadata=_meta("rival"))
    assert [item.HasField("response") for item in out.results] == [True, True]
    replay = await stub.Check(_request(1), metadata=_meta("acme"))
    assert replay.decision.violation  # acme's seq 1 is still the red-light step


async def test_rest_batches_act_as_their_callers_tenant() -> None:
    app = create_app(ServerSettings(), make_core())
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://guard") as c:
        assert (await c.post("/v1/guard/check", json=_body(1), headers=auth("acme"))).status_code == 200
        r = await c.post(
            "/v1/guard/check:batch",
            json={"steps": [_body(1, "green"), _body(2, "green")]},
            headers=auth("rival"),
        )
        assert [item["status"] for item in r.json()["results"]] == [200, 200]
        conflict = await c.post("/v1/guard/check", json=_body(1, "green"), headers=auth("acme"))
        assert conflict.status_code == 409
        # Without a key a batch is refused as a whole.
        assert (await c.post("/v1/guard/check:batch", json={"steps": [_body(3)]})).status_code == 401


async def test_oversized_input_is_refused_before_decoding() -> None:
    app = create_app(ServerSettings(max_body_bytes=4096), make_core(max_frame_b64_bytes=1000))
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://guard") as c:

        async def chunks() -> AsyncIterator[bytes]:
            for _ in range(10):
                yield b" " * 1000

        # A chunked body (no content-length) is cut off as it streams in.
        r = await c.post(
            "/v1/guard/check", content=chunks(), headers={**auth("acme"), "content-type": "application/json"}
        )
        assert r.status_code == 413
        # A frame over the base64 limit is refused by its length: this one is not even valid base64.
        frame = {"jpeg_b64": "%" * 1001}
        r = await c.post("/v1/guard/check", json=_body(1) | {"frame": frame}, headers=auth("acme"))
        assert r.status_code == 413 and "limit is 1000" in r.text


async def test_oversized_grpc_messages_are_refused(stub: gateway_pb2_grpc.GuardAsyncStub) -> None:
    request = _request(1)
    request.frame.jpeg = b"\xff\xd8" + b"\0" * (64 * 1024 * 1024)  # over the server's 64 MiB message limit
    with pytest.raises(grpc.aio.AioRpcError) as err:
        await stub.Check(request, metadata=_meta("acme"))
    assert err.value.code() is grpc.StatusCode.RESOURCE_EXHAUSTED


async def test_no_api_key_in_logs_errors_or_metrics(
    fake_openai: FakeOpenAI, caplog: pytest.LogCaptureFixture
) -> None:
    from services.revision.settings import RevisionSettings

    model_key = "sk-model-secret-0123456789"
    caplog.set_level(logging.DEBUG)
    seen: list[str] = []
    for script in ("e500", "garbage", "hang"):
        revision = RevisionSettings(
            model_url=fake_openai.base_url(script), api_key=model_key, deadline_ms=200, request_timeout_s=0.5
        )
        async with gateway(revision=revision) as (client, _core):
            r = await client.post("/v1/guard/check", json=_body(1))  # a violation: revised, audited
            assert r.status_code == 200 and r.json()["revised"]
            seen.append(r.text)
            for header in ("Bearer wrong-key-987", "Basic fault-key", "fault-key"):
                bad = await client.post("/v1/guard/check", json=_body(2), headers={"authorization": header})
                assert bad.status_code in (401, 403)
                seen.append(bad.text)
            seen.append((await client.get("/metrics")).text)
    assert any(r.name == "guardad.audit" for r in caplog.records)
    formatter = JsonFormatter()
    seen += [formatter.format(record) for record in caplog.records]
    for text in seen:
        for secret in (model_key, "fault-key", "wrong-key-987"):
            assert secret not in text
