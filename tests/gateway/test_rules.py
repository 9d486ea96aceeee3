"""The rule set over the public API: GET /v1/rules and Guard/GetRules list it; POST /v1/rules:reload (admin
key only) reloads it, validated before the swap; in remote mode both go to the logic service's rules."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import grpc
import grpc.aio
import httpx
import pytest

from services.core.errors import InvalidInput
from services.core.settings import ServerSettings
from services.core.version import SERVER_VERSION
from services.core.wire import rules_from_proto
from services.gateway.auth import ApiKeyAuth
from services.gateway.core import GatewayCore
from services.gateway.grpc_service import create_grpc_server
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.client import GrpcLogicClient
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.grpc_service import create_grpc_server as logic_grpc_server
from services.logic.rules import rules_version
from services.logic.settings import DEFAULT_RULES, LogicSettings
from services.proto_gen.guardad.v1 import gateway_pb2_grpc, types_pb2
from tests.multi_worker import FRESH_CONNECTIONS, settle, versions
from tests.redis_server import ensure_redis_url, free_port, unique_prefix

RULES_A = DEFAULT_RULES.read_text(encoding="utf-8")
RULES_B = RULES_A.replace('"Red light detected."', '"Red light (rule set B)."')
RSS_ONLY = DEFAULT_RULES.parent / "rss_only.mln"
TENANT = {"authorization": "Bearer key-acme"}
ADMIN = {"authorization": "Bearer admin-key"}
RED = {
    "session_id": "car-1",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"lateral": "straight", "longitudinal": "accelerate"},
    "environment": {"traffic_light": "red"},
}


def _gateway(path: Path) -> GatewayCore:
    path.write_text(RULES_A, encoding="utf-8")
    logic = LogicCore.from_settings(LogicSettings(rules_path=path))
    return GatewayCore(logic, settings=GatewaySettings(api_keys="key-acme=acme", admin_api_keys="admin-key"))


@pytest.fixture
async def client(tmp_path: Path) -> AsyncIterator[httpx.AsyncClient]:
    app = create_app(ServerSettings(), _gateway(tmp_path / "rules.mln"))
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://guard") as c:
        yield c


async def test_rules_lists_constraints_and_formulas_with_weights(client: httpx.AsyncClient) -> None:
    assert (await client.get("/v1/rules")).status_code == 401
    r = await client.get("/v1/rules", headers=TENANT)
    assert r.status_code == 200
    body = r.json()
    assert body["version"] == rules_version(RULES_A) and body["server_version"] == SERVER_VERSION
    assert body["source"].endswith("rules.mln")
    red = next(c for c in body["constraints"] if c["name"] == "stop_for_red")
    assert red["hard"] and red["reason"] == "Red light detected." and red["threshold"] == 0.5
    assert "straight/stop" in red["allowed"] and "straight/accelerate" not in red["allowed"]
    formulas = {f["text"]: f["weight"] for f in body["formulas"]}
    assert formulas["Solid_Red_Light => stop_for_red."] is None  # a hard rule has no weight
    assert any(isinstance(w, float) and w < 0 for w in formulas.values())  # the priors
    logic = SafetyLogic.from_settings(LogicSettings())
    assert len(body["constraints"]) == len(logic.rules.constraints)
    assert len(body["formulas"]) == len(logic.rules.formulas)


async def test_grpc_get_rules_is_the_rest_twin(tmp_path: Path) -> None:
    core = _gateway(tmp_path / "rules.mln")
    app = create_app(ServerSettings(), core)
    server, port = create_grpc_server(core, "127.0.0.1:0")
    await server.start()
    try:
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub = gateway_pb2_grpc.GuardStub(channel)
            meta = (("authorization", TENANT["authorization"]),)
            message = await stub.GetRules(types_pb2.GetRulesRequest(), metadata=meta)
            with pytest.raises(grpc.aio.AioRpcError) as err:
                await stub.GetRules(types_pb2.GetRulesRequest())
            assert err.value.code() is grpc.StatusCode.UNAUTHENTICATED
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://g") as c:
            rest = (await c.get("/v1/rules", headers=TENANT)).json()
    finally:
        await server.stop(None)
    assert rules_from_proto(message).model_dump(mode="json") == rest


async def test_reload_needs_the_admin_key(client: httpx.AsyncClient) -> None:
    assert (await client.post("/v1/rules:reload")).status_code == 401
    r = await client.post("/v1/rules:reload", headers=TENANT)
    assert r.status_code == 403 and "admin key" in r.json()["detail"]
    assert (
        await client.post("/v1/rules:reload", headers={"authorization": "Bearer nope"})
    ).status_code == 403
    # ... and an admin key is not a tenant's: it cannot decide steps.
    assert (await client.post("/v1/guard/check", json=RED, headers=ADMIN)).status_code == 403
    assert (await client.post("/v1/rules:reload", headers=ADMIN)).status_code == 200


def test_an_admin_key_may_not_be_a_tenant_key() -> None:
    with pytest.raises(InvalidInput, match="also a tenant's API key"):
        ApiKeyAuth.from_settings(GatewaySettings(api_keys="same=acme", admin_api_keys="same"))


async def test_reload_swaps_a_valid_file_and_rejects_a_bad_one(tmp_path: Path) -> None:
    path = tmp_path / "rules.mln"
    app = create_app(ServerSettings(), _gateway(path))
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://guard") as client:
        first = (await client.post("/v1/guard/check", json=RED, headers=TENANT)).json()
        path.write_text(RULES_B, encoding="utf-8")
        reloaded = await client.post("/v1/rules:reload", headers=ADMIN)
        assert reloaded.status_code == 200 and reloaded.json()["version"] == rules_version(RULES_B)
        second = (await client.post("/v1/guard/check", json=RED | {"seq": 2}, headers=TENANT)).json()
        path.write_text(RULES_B + '\nconstraint Bad hard : Stop "x"\n', encoding="utf-8")
        rejected = await client.post("/v1/rules:reload", headers=ADMIN)
        listed = (await client.get("/v1/rules", headers=TENANT)).json()
        third = (await client.post("/v1/guard/check", json=RED | {"seq": 3}, headers=TENANT)).json()
    assert (
        first["rules_version"] == rules_version(RULES_A)
        and first["violated"][0]["reason"] == "Red light detected."
    )
    assert second["rules_version"] == rules_version(RULES_B)
    assert second["violated"][0]["reason"] == "Red light (rule set B)."
    assert rejected.status_code == 400 and rejected.json()["error"] == "RuleError"
    assert rejected.json()["detail"].startswith(f"{path}:")
    assert listed["version"] == third["rules_version"] == rules_version(RULES_B)  # the old rules stay


async def test_reload_on_a_multi_worker_gateway_reaches_every_worker(tmp_path: Path) -> None:
    """`guardad serve` with two workers: the request's worker validates the file, then has every worker reload
    it; a bad file is refused by the first and reaches none."""
    path = tmp_path / "rules.mln"
    path.write_text(RULES_A, encoding="utf-8")
    port = free_port()
    env = {
        **os.environ,
        "GUARDAD_PORT": str(port),
        "GUARDAD_GRPC_PORT": str(free_port()),
        "GUARDAD_WORKERS": "2",
        "GUARDAD_GATEWAY_PERCEPTION": "false",
        "GUARDAD_GATEWAY_API_KEYS": "key-acme=acme",
        "GUARDAD_GATEWAY_ADMIN_API_KEYS": "admin-key",
        "GUARDAD_GATEWAY_HISTORY_STORE": "off",
        "GUARDAD_LOGIC_STORE": "redis",
        "GUARDAD_LOGIC_REDIS_URL": ensure_redis_url(),
        "GUARDAD_LOGIC_REDIS_PREFIX": unique_prefix(),
        "GUARDAD_LOGIC_RULES_PATH": str(path),
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "clients.cli", "serve"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    a, b = rules_version(RULES_A), rules_version(RULES_B)
    try:
        async with httpx.AsyncClient(
            base_url=f"http://127.0.0.1:{port}", timeout=5.0, limits=FRESH_CONNECTIONS
        ) as client:
            assert await settle(client, "/v1/rules", a, proc, 90.0, headers=TENANT) == {a}
            await asyncio.sleep(2.0)  # both workers up (each binds the port when it is ready)
            path.write_text(RULES_B, encoding="utf-8")
            reloaded = await client.post("/v1/rules:reload", headers=ADMIN)
            assert reloaded.status_code == 200 and reloaded.json()["version"] == rules_version(RULES_B)
            assert await settle(client, "/v1/rules", b, proc, 20.0, headers=TENANT) == {b}

            path.write_text(RULES_B + '\nconstraint Bad hard : Stop "x"\n', encoding="utf-8")
            rejected = await client.post("/v1/rules:reload", headers=ADMIN)
            assert rejected.status_code == 400 and rejected.json()["error"] == "RuleError"
            await asyncio.sleep(1.0)
            assert await versions(client, "/v1/rules", 24, TENANT) == {b}  # no worker took the bad file
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert proc.returncode == 0


async def test_remote_mode_lists_the_logic_services_rules_and_refuses_a_reload() -> None:
    logic = LogicCore.from_settings(LogicSettings(rules_path=RSS_ONLY))
    server, port = logic_grpc_server(logic, "127.0.0.1:0")
    await server.start()
    core = GatewayCore(
        GrpcLogicClient(f"127.0.0.1:{port}"),
        settings=GatewaySettings(api_keys="key-acme=acme", admin_api_keys="admin-key"),
    )
    try:
        app = create_app(ServerSettings(), core)
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://g") as client:
            listed = (await client.get("/v1/rules", headers=TENANT)).json()
            reload = await client.post("/v1/rules:reload", headers=ADMIN)
    finally:
        await core.close()
        await server.stop(None)
        await logic.close()
    assert listed == logic.logic.describe().model_dump(mode="json")
    assert listed["version"] == rules_version(RSS_ONLY.read_text(encoding="utf-8"))
    assert reload.status_code == 409 and "SIGHUP" in reload.json()["detail"]
