"""The rule set over the public API: GET /v1/rules and Guard/GetRules list it (the caller's tenant's: its own,
or the default); POST /v1/rules:reload (admin key only) reloads every rule file, validated before the swap; in
remote mode both go to the logic service's rules (the reload forwarded to the logic process it reaches)."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import grpc
import grpc.aio
import httpx
import pytest

from services.core.domain import Step
from services.core.errors import InvalidInput
from services.core.settings import ServerSettings
from services.core.version import SERVER_VERSION
from services.core.wire import rules_from_proto, step_to_proto
from services.gateway.app import build_gateway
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
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc, types_pb2
from tests.multi_worker import FRESH_CONNECTIONS, settle, versions
from tests.redis_server import ensure_redis_url, free_port, unique_prefix

RULES_A = DEFAULT_RULES.read_text(encoding="utf-8")
RULES_B = RULES_A.replace('"Red light detected."', '"Red light (rule set B)."')
RSS_ONLY = DEFAULT_RULES.parent / "rss_only.mln"
TENANT = {"authorization": "Bearer key-acme"}
BETA = {"authorization": "Bearer key-beta"}
TENANT_KEYS = "key-acme=acme,key-beta=beta"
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


def _tenant_files(tmp_path: Path) -> tuple[Path, Path]:
    """The default rule file (the shipped rules) and beta's own (no light rules: a red light forbids nothing)."""
    default, beta = tmp_path / "default.mln", tmp_path / "beta.mln"
    default.write_text(RULES_A, encoding="utf-8")
    beta.write_text(RSS_ONLY.read_text(encoding="utf-8"), encoding="utf-8")
    return default, beta


def _tenant_logic(tmp_path: Path) -> tuple[LogicCore, Path]:
    default, beta = _tenant_files(tmp_path)
    return LogicCore.from_settings(LogicSettings(rules_path=default, tenant_rules={"beta": beta})), beta


async def _check(client: httpx.AsyncClient, headers: dict[str, str], seq: int) -> dict[str, Any]:
    r = await client.post("/v1/guard/check", json=RED | {"seq": seq}, headers=headers)
    assert r.status_code == 200, r.text
    body: dict[str, Any] = r.json()
    return body


async def _grpc_rules_and_check(port: int, headers: dict[str, str], seq: int) -> tuple[str, str, bool]:
    """Guard/GetRules and Guard/Check for the key in ``headers``: the version listed, decided with, and δ_t."""
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub = gateway_pb2_grpc.GuardStub(channel)
        meta = (("authorization", headers["authorization"]),)
        listed = rules_from_proto(await stub.GetRules(types_pb2.GetRulesRequest(), metadata=meta))
        step = Step.model_validate(RED | {"seq": seq})
        checked = await stub.Check(gateway_pb2.CheckRequest(step=step_to_proto(step)), metadata=meta)
    return listed.version, checked.decision.rules_version, checked.decision.violation


async def test_each_tenant_lists_and_is_decided_on_its_own_rules(tmp_path: Path) -> None:
    """Embedded: beta's rules have no stop_for_red, so the same red-light step is a violation for acme (the
    default rules) and not for beta, over REST and gRPC; each lists, and reports, its own rules_version."""
    logic, _ = _tenant_logic(tmp_path)
    core = GatewayCore(logic, settings=GatewaySettings(api_keys=TENANT_KEYS, admin_api_keys="admin-key"))
    server, port = create_grpc_server(core, "127.0.0.1:0")
    await server.start()
    a, rss = rules_version(RULES_A), rules_version(RSS_ONLY.read_text(encoding="utf-8"))
    try:
        app = create_app(ServerSettings(), core)
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://g") as client:
            acme_rules = (await client.get("/v1/rules", headers=TENANT)).json()
            beta_rules = (await client.get("/v1/rules", headers=BETA)).json()
            acme = await _check(client, TENANT, 1)
            beta = await _check(client, BETA, 1)
        over_grpc = [await _grpc_rules_and_check(port, h, 2) for h in (TENANT, BETA)]
    finally:
        await server.stop(None)
        await core.close()
    assert acme_rules["version"] == a and "stop_for_red" in {c["name"] for c in acme_rules["constraints"]}
    assert beta_rules["version"] == rss and "stop_for_red" not in {
        c["name"] for c in beta_rules["constraints"]
    }
    assert beta_rules["source"].endswith("beta.mln")
    assert acme["violation"] and acme["violated"][0]["constraint"] == "stop_for_red"
    assert acme["rules_version"] == a
    assert not beta["violation"] and beta["action"]["longitudinal"] == "accelerate"
    assert beta["rules_version"] == rss
    assert over_grpc == [(a, a, True), (rss, rss, False)]


async def test_remote_mode_lists_each_tenants_rules_and_forwards_a_reload(tmp_path: Path) -> None:
    """Remote mode: the gateway lists and decides on the logic service's rules of the caller's tenant (REST and
    gRPC), and POST /v1/rules:reload is forwarded (Logic/ReloadRules): its answer, or its RuleError (400),
    the old rules staying."""
    logic, beta_file = _tenant_logic(tmp_path)
    logic_server, logic_port = logic_grpc_server(logic, "127.0.0.1:0")
    await logic_server.start()
    core = GatewayCore(
        GrpcLogicClient(f"127.0.0.1:{logic_port}"),
        settings=GatewaySettings(api_keys=TENANT_KEYS, admin_api_keys="admin-key"),
    )
    server, port = create_grpc_server(core, "127.0.0.1:0")
    await server.start()
    a, b, rss = (
        rules_version(RULES_A),
        rules_version(RULES_B),
        rules_version(RSS_ONLY.read_text(encoding="utf-8")),
    )
    try:
        app = create_app(ServerSettings(), core)
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://g") as client:
            listed = {
                k: (await client.get("/v1/rules", headers=h)).json()
                for k, h in (("acme", TENANT), ("beta", BETA))
            }
            before = [await _check(client, h, 1) for h in (TENANT, BETA)]
            over_grpc = [await _grpc_rules_and_check(port, h, 2) for h in (TENANT, BETA)]
            beta_file.write_text(RULES_B, encoding="utf-8")  # beta now has the light rules, with B's reason
            refused = await client.post("/v1/rules:reload", headers=BETA)
            reloaded = await client.post("/v1/rules:reload", headers=ADMIN)
            after = [await _check(client, h, 3) for h in (TENANT, BETA)]
            beta_file.write_text(RULES_B + '\nconstraint Bad hard : Stop "x"\n', encoding="utf-8")
            rejected = await client.post("/v1/rules:reload", headers=ADMIN)
            kept = (await client.get("/v1/rules", headers=BETA)).json()["version"]
            last = await _check(client, BETA, 4)
    finally:
        await server.stop(None)
        await core.close()
        await logic_server.stop(None)
        await logic.close()
    assert listed["acme"] == (await logic.rules("acme")).model_dump(mode="json")
    assert listed["acme"]["version"] == a and listed["beta"]["version"] == rss
    assert [d["rules_version"] for d in before] == [a, rss] and [d["violation"] for d in before] == [
        True,
        False,
    ]
    assert over_grpc == [(a, a, True), (rss, rss, False)]
    assert refused.status_code == 403
    assert reloaded.status_code == 200, reloaded.text
    assert reloaded.json()["version"] == a and reloaded.json()["tenants"] == {"beta": b}
    assert [d["rules_version"] for d in after] == [a, b]
    assert after[1]["violation"] and after[1]["violated"][0]["reason"] == "Red light (rule set B)."
    assert after[0]["violated"][0]["reason"] == "Red light detected."
    assert rejected.status_code == 400 and rejected.json()["error"] == "RuleError"
    assert rejected.json()["detail"].startswith(f"{beta_file}:")
    assert kept == last["rules_version"] == b  # the old rules stay


async def test_a_remote_logic_process_reloads_every_worker_through_the_gateway(tmp_path: Path) -> None:
    """`guardad serve logic` with two workers, tenant rules and the service token; the gateway in remote mode
    (with the token) forwards a reload: the worker the call reaches validates every file, then has every
    worker reload (each logic worker then lists beta's new rules); a bad file reaches none. The logic
    service's REST reload does the same."""
    default, beta_file = _tenant_files(tmp_path)
    token = tmp_path / "token"
    token.write_text("a-service-token\n", encoding="utf-8")
    port, grpc_port = free_port(), free_port()
    env = {
        **os.environ,
        "GUARDAD_PORT": str(port),
        "GUARDAD_GRPC_PORT": str(grpc_port),
        "GUARDAD_WORKERS": "2",
        "GUARDAD_SERVICE_TOKEN_FILE": str(token),
        "GUARDAD_LOGIC_STORE": "redis",
        "GUARDAD_LOGIC_REDIS_URL": ensure_redis_url(),
        "GUARDAD_LOGIC_REDIS_PREFIX": unique_prefix(),
        "GUARDAD_LOGIC_RULES_PATH": str(default),
        "GUARDAD_LOGIC_TENANT_RULES": f"beta={beta_file}",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "clients.cli", "serve", "logic"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rss, a, b = (rules_version(t) for t in (RSS_ONLY.read_text(encoding="utf-8"), RULES_A, RULES_B))
    gateway = await build_gateway(
        GatewaySettings(
            logic_target=f"127.0.0.1:{grpc_port}",
            service_token_file=token,
            perception=False,
            api_keys=TENANT_KEYS,
            admin_api_keys="admin-key",
            history_store="off",
            remote_timeout_s=5.0,
        )
    )
    service = {"x-guardad-service-token": "a-service-token"}
    try:
        async with (
            httpx.AsyncClient(
                base_url=f"http://127.0.0.1:{port}", timeout=5.0, limits=FRESH_CONNECTIONS
            ) as logic_rest,
            httpx.AsyncClient(
                transport=httpx.ASGITransport(app=create_app(ServerSettings(), gateway)), base_url="http://g"
            ) as client,
        ):
            path = "/v1/logic/beta/rules"
            assert await settle(logic_rest, path, rss, proc, 90.0, headers=service) == {rss}
            await asyncio.sleep(2.0)  # both workers up (each binds the port when it is ready)
            assert (await client.get("/v1/rules", headers=BETA)).json()["version"] == rss
            beta_file.write_text(RULES_B, encoding="utf-8")
            reloaded = await client.post("/v1/rules:reload", headers=ADMIN)
            assert reloaded.status_code == 200, reloaded.text
            assert reloaded.json()["tenants"] == {"beta": b}
            assert await settle(logic_rest, path, b, proc, 20.0, headers=service) == {b}
            assert (await _check(client, BETA, 1))["rules_version"] == b

            beta_file.write_text(RULES_B + '\nconstraint Bad hard : Stop "x"\n', encoding="utf-8")
            rejected = await client.post("/v1/rules:reload", headers=ADMIN)
            assert rejected.status_code == 400 and rejected.json()["error"] == "RuleError"
            await asyncio.sleep(1.0)
            assert await versions(logic_rest, path, 24, service) == {b}  # no worker took the bad file

            beta_file.write_text(RULES_A, encoding="utf-8")  # the logic service's own REST twin does the same
            own = await logic_rest.post("/v1/logic/rules:reload", headers=service)
            assert own.status_code == 200 and own.json()["tenants"] == {"beta": a}
            assert await settle(logic_rest, path, a, proc, 20.0, headers=service) == {a}
    finally:
        await gateway.close()
        proc.terminate()
        proc.wait(timeout=30)
    assert proc.returncode == 0
