"""Service-to-service auth on a real logic service (grpc.aio and uvicorn, over mutual TLS): a caller without the
service token, or with another, is refused before the tenant it names is read; the gateway's client, which
sends it, is answered; health and metrics stay open; the gateway composed in remote mode sends it."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import grpc
import grpc.aio
import httpx
import pytest
import uvicorn
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

from services.core.domain import Step
from services.core.errors import InvalidInput, Unauthenticated
from services.core.service_auth import TOKEN_HEADER, read_token
from services.core.settings import ServerSettings
from services.core.tls import ClientTls, ServerTls
from services.gateway.app import build_gateway
from services.gateway.settings import GatewaySettings
from services.logic.client import GrpcLogicClient
from services.logic.convert import step_to_proto
from services.logic.core import LogicCore
from services.logic.grpc_service import create_grpc_server
from services.logic.rest import create_app
from services.logic.settings import LogicSettings
from services.proto_gen.guardad.v1 import logic_pb2, logic_pb2_grpc
from tests.redis_server import free_port
from tests.tls_certs import Authority

TOKEN = "s3rvice-token-from-a-secret"
STEP = Step.model_validate(
    {"session_id": "car-1", "seq": 1, "timestamp": 0.0, "action": {"text": "keep going"}}
)


@pytest.fixture
def files(tmp_path: Path) -> dict[str, Path]:
    ca = Authority(tmp_path, "internal")
    server, gateway = ca.issue("logic"), ca.issue("gateway", client=True)
    token = tmp_path / "token"
    token.write_text(TOKEN + "\n", encoding="utf-8")
    return {"ca": ca.cert_file, "cert": server.cert, "key": server.key, "client_cert": gateway.cert,
            "client_key": gateway.key, "token": token}  # fmt: skip


@pytest.fixture
async def logic(files: dict[str, Path]) -> AsyncIterator[tuple[str, ClientTls]]:
    """A logic service's gRPC server requiring mutual TLS and the service token; yields its target."""
    core = LogicCore.from_settings(LogicSettings(store="memory"))
    tls = ServerTls(files["cert"], files["key"], files["ca"])
    server, port = create_grpc_server(
        core, "127.0.0.1:0", tls.grpc_credentials(), service_token=read_token(files["token"])
    )
    await server.start()
    try:
        yield f"127.0.0.1:{port}", ClientTls(files["ca"], files["client_cert"], files["client_key"])
    finally:
        await server.stop(0)
        await core.close()


async def test_grpc_refuses_callers_without_the_token(logic: tuple[str, ClientTls]) -> None:
    target, tls = logic
    update = logic_pb2.UpdateRequest(tenant="acme", step=step_to_proto(STEP))
    for metadata in ((), ((TOKEN_HEADER, "guessed"),)):
        async with grpc.aio.secure_channel(target, tls.grpc_credentials()) as channel:
            with pytest.raises(grpc.aio.AioRpcError) as info:
                await logic_pb2_grpc.LogicStub(channel).Update(update, metadata=metadata, timeout=3)
            assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
            assert "gateway only" in (info.value.details() or "")
            reflect = reflection_pb2_grpc.ServerReflectionStub(channel).ServerReflectionInfo(
                iter([reflection_pb2.ServerReflectionRequest(list_services="")]), metadata=metadata
            )
            with pytest.raises(grpc.aio.AioRpcError) as info:
                _ = [r async for r in reflect]
            assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
            # Health stays open (probes carry no token).
            health = await health_pb2_grpc.HealthStub(channel).Check(  # type: ignore[attr-defined]
                health_pb2.HealthCheckRequest(), metadata=metadata, timeout=3
            )
            assert health.status == health_pb2.HealthCheckResponse.SERVING
    anonymous = GrpcLogicClient(target, timeout_s=3.0, tls=tls)
    gateway = GrpcLogicClient(target, timeout_s=3.0, tls=tls, service_token=TOKEN)
    try:
        with pytest.raises(Unauthenticated):
            await anonymous.update("acme", STEP)
        result = await gateway.update("acme", STEP)
        assert result.decision.seq == 1 and not result.decision.violation
        assert (await gateway.rules()).version
    finally:
        await anonymous.close()
        await gateway.close()


async def test_rest_refuses_callers_without_the_token(files: dict[str, Path]) -> None:
    core = LogicCore.from_settings(LogicSettings(store="memory"))
    server = ServerSettings(port=free_port(), service_token_file=files["token"])
    rest = uvicorn.Server(
        uvicorn.Config(create_app(server, core), host="127.0.0.1", port=server.port, log_level="warning")
    )
    task = asyncio.create_task(rest.serve())
    while not rest.started:
        await asyncio.sleep(0.01)
    body = STEP.model_dump(mode="json", by_alias=True, exclude_none=True)
    path = "/v1/logic/acme/sessions/car-1/steps"
    try:
        async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{server.port}") as http:
            assert (await http.post(path, json=body)).status_code == 401
            refused = await http.post(path, json=body, headers={TOKEN_HEADER: "guessed"})
            assert refused.status_code == 401 and refused.json()["error"] == "Unauthenticated"
            assert (await http.get("/v1/logic/rules")).status_code == 401
            answered = await http.post(path, json=body, headers={TOKEN_HEADER: TOKEN})
            assert answered.status_code == 200 and answered.json()["decision"]["seq"] == 1
            for open_path in ("/health/live", "/health/ready", "/metrics"):
                assert (await http.get(open_path)).status_code == 200, open_path
    finally:
        rest.should_exit = True
        await task
        await core.close()


async def test_the_gateway_in_remote_mode_sends_the_token(
    logic: tuple[str, ClientTls], files: dict[str, Path]
) -> None:
    target, _ = logic
    tls = {
        "tls_ca_file": files["ca"],
        "tls_cert_file": files["client_cert"],
        "tls_key_file": files["client_key"],
    }
    with_token = GatewaySettings(
        logic_target=target, perception=False, auth_disabled=True, service_token_file=files["token"], **tls
    )
    core = await build_gateway(with_token)
    try:
        assert await core.ready()
        assert (await core.rules("default")).version
        assert (await core.reload_rules()).version  # the forwarded reload carries the token too
    finally:
        await core.close()
    core = await build_gateway(
        GatewaySettings(logic_target=target, perception=False, auth_disabled=True, **tls)
    )
    try:
        with pytest.raises(Unauthenticated):
            await core.rules("default")
        with pytest.raises(Unauthenticated):
            await core.reload_rules()
    finally:
        await core.close()


def test_an_empty_or_missing_token_file_is_refused(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.write_text("\n", encoding="utf-8")
    with pytest.raises(InvalidInput, match="is empty"):
        read_token(empty)
    with pytest.raises(InvalidInput, match="cannot read"):
        read_token(tmp_path / "missing")
