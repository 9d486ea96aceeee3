"""Per-tenant rule sets (GUARDAD_LOGIC_TENANT_RULES): the setting's format and limits, a bad file refused at
start, each tenant decided on (and reporting) its own rules in every path of the core (a step, a resubmission,
the degraded answer), one reload for all of them (every file validated before any swap), and the logic
service's own rules endpoints (REST in process, gRPC on a real server) per tenant."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import grpc
import grpc.aio
import httpx
import pytest
from pydantic import ValidationError

from services.core.domain import Decision, Step
from services.core.error_details import error_from_rpc
from services.core.errors import NotReady, RuleError, TooLarge
from services.core.settings import ServerSettings
from services.core.wire import rules_from_proto, step_to_proto
from services.logic.convert import reloaded_from_proto
from services.logic.core import LogicCore
from services.logic.grpc_service import create_grpc_server
from services.logic.rest import create_app
from services.logic.rules import rules_version
from services.logic.settings import DEFAULT_RULES, LogicSettings
from services.logic.store import AppendResult, MemoryWindowStore, SessionKey, StoredStep
from services.proto_gen.guardad.v1 import logic_pb2, logic_pb2_grpc

RULES_A = DEFAULT_RULES.read_text(encoding="utf-8")
RULES_A2 = RULES_A.replace('"Red light detected."', '"Red light (acme, edited)."')
# The default rule set of these tests: a red light allows only a full stop, with its own reason.
STRICT_RED = 'constraint stop_for_red          hard : Stop v Decelerate   "Red light detected."'
assert STRICT_RED in RULES_A
STRICT = RULES_A.replace(STRICT_RED, 'constraint stop_for_red          hard : Stop   "Red light: stop."')
# No light rules at all: a red light constrains nothing.
RSS = (DEFAULT_RULES.parent / "rss_only.mln").read_text(encoding="utf-8")
BAD = RSS + "\nSolid_Red_Lite => rss_stop.\n"


def _red(seq: int, session: str = "car-1", longitudinal: str = "accelerate") -> Step:
    return Step.model_validate(
        {
            "session_id": session,
            "seq": seq,
            "timestamp": seq * 0.1,
            "action": {"lateral": "straight", "longitudinal": longitudinal},
            "environment": {"traffic_light": "red"},
        }
    )


def _red_reason(decision: Decision) -> str | None:
    return next((v.reason for v in decision.violated if v.constraint == "stop_for_red"), None)


def _files(tmp_path: Path) -> dict[str, Path]:
    files = {
        "default": tmp_path / "default.mln",
        "acme": tmp_path / "acme.mln",
        "beta": tmp_path / "beta.mln",
    }
    for path, text in zip(files.values(), (STRICT, RULES_A, RSS), strict=True):
        path.write_text(text, encoding="utf-8")
    return files


def _settings(files: dict[str, Path]) -> LogicSettings:
    return LogicSettings(
        rules_path=files["default"], tenant_rules=f"acme={files['acme']}, beta={files['beta']}"
    )


def _core(files: dict[str, Path], store: MemoryWindowStore | None = None) -> LogicCore:
    rules = LogicCore.from_settings(_settings(files))
    if store is None:
        return rules
    return LogicCore(rules.logic, store, tenants=rules.rule_sets.tenants)


# --- the setting ---------------------------------------------------------------------------------------------
def test_the_setting_reads_tenant_path_pairs_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("GUARDAD_LOGIC_TENANT_RULES", " acme=/rules/a.mln , beta=/rules/b=1.mln,")
    assert LogicSettings().tenant_rules == (("acme", Path("/rules/a.mln")), ("beta", Path("/rules/b=1.mln")))
    monkeypatch.delenv("GUARDAD_LOGIC_TENANT_RULES")
    assert LogicSettings().tenant_rules == ()


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("acme", "entries are 'tenant=path', comma-separated; got 'acme'"),
        ("=/a.mln", "entries are 'tenant=path'"),
        ("acme=", "entries are 'tenant=path'"),
        ("acme=/a.mln,acme=/b.mln", "names tenant 'acme' twice"),
        ("ac me=/a.mln", "is not a tenant name"),
        ("a" * 257 + "=/a.mln", "is not a tenant name (at most 256 characters"),
    ],
)
def test_a_malformed_setting_is_refused_clearly(value: str, message: str) -> None:
    with pytest.raises(ValidationError, match="GUARDAD_LOGIC_TENANT_RULES") as err:
        LogicSettings(tenant_rules=value)
    assert message in str(err.value)


def test_the_number_of_tenant_rule_sets_is_limited() -> None:
    three = "a=/a.mln,b=/b.mln,c=/c.mln"
    assert len(LogicSettings(tenant_rules=three, max_tenant_rule_sets=3).tenant_rules) == 3
    with pytest.raises(ValidationError, match=r"names 3 tenants; the limit is 2 \(GUARDAD_LOGIC_MAX_TENANT"):
        LogicSettings(tenant_rules=three, max_tenant_rule_sets=2)
    assert LogicSettings().max_tenant_rule_sets == 64


def test_a_bad_missing_or_too_large_tenant_file_fails_the_start(tmp_path: Path) -> None:
    files = _files(tmp_path)
    files["beta"].write_text(BAD, encoding="utf-8")
    with pytest.raises(RuleError) as err:
        LogicCore.from_settings(_settings(files))
    line = BAD.count("\n")
    assert err.value.message.startswith(f"{files['beta']}:{line}:1: unknown predicate 'Solid_Red_Lite'")
    files["beta"].unlink()
    with pytest.raises(RuleError, match="cannot read the rule file"):
        LogicCore.from_settings(_settings(files))
    files["beta"].write_text(RSS, encoding="utf-8")
    limit = files["default"].stat().st_size  # the default file fits, acme's is larger
    assert files["acme"].stat().st_size > limit
    with pytest.raises(TooLarge, match=f"{files['acme']}: .* the rule file limit is {limit}"):
        LogicCore.from_settings(_settings(files).model_copy(update={"max_rules_bytes": limit}))


def test_a_server_with_a_bad_tenant_file_does_not_start(tmp_path: Path) -> None:
    """`guardad serve logic` exits 2 with the file:line:col error, as for a bad default rule file."""
    bad = tmp_path / "beta.mln"
    bad.write_text(BAD, encoding="utf-8")
    env = {
        **os.environ,
        "GUARDAD_PORT": "0",
        "GUARDAD_GRPC_PORT": "0",
        "GUARDAD_LOGIC_STORE": "memory",
        "GUARDAD_LOGIC_TENANT_RULES": f"beta={bad}",
    }
    proc = subprocess.run(
        [sys.executable, "-m", "clients.cli", "serve", "logic"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert f"guardad: {bad}:{BAD.count(chr(10))}:1: unknown predicate 'Solid_Red_Lite'" in proc.stderr


# --- deciding ------------------------------------------------------------------------------------------------
async def test_each_tenant_is_decided_on_its_own_rules_and_reports_their_version(tmp_path: Path) -> None:
    core = _core(_files(tmp_path))
    acme = (await core.update("acme", _red(1))).decision
    beta = (await core.update("beta", _red(1))).decision
    other = (await core.update("gamma", _red(1))).decision  # no rules of its own: the default
    assert acme.violation and _red_reason(acme) == "Red light detected."
    assert acme.action.longitudinal == "decelerate"  # acme's stop_for_red allows it
    assert acme.rules_version == rules_version(RULES_A)
    assert not beta.violation and beta.action.longitudinal == "accelerate"
    assert beta.rules_version == rules_version(RSS)
    assert (
        other.violation and _red_reason(other) == "Red light: stop." and other.action.longitudinal == "stop"
    )
    assert other.rules_version == rules_version(STRICT)
    assert (await core.rules("acme")).version == rules_version(RULES_A)
    assert (await core.rules("beta")).version == rules_version(RSS)
    assert (await core.rules("gamma")).version == (await core.rules()).version == rules_version(STRICT)
    assert "stop_for_red" not in {c.name for c in (await core.rules("beta")).constraints}
    series = {s.labels["version"]: s.value for s in core.metrics.rules_info.collect()[0].samples}
    assert series == {rules_version(t): 1.0 for t in (STRICT, RULES_A, RSS)}


async def test_a_resubmission_is_checked_against_the_tenants_rules(tmp_path: Path) -> None:
    core = _core(_files(tmp_path))
    for tenant in ("acme", "gamma"):
        assert (await core.update(tenant, _red(1))).decision.violation
    # Braking to decelerate satisfies acme's stop_for_red, not the default's (stop only).
    acme = (await core.resubmit("acme", _red(1, longitudinal="decelerate"))).decision
    other = (await core.resubmit("gamma", _red(1, longitudinal="decelerate"))).decision
    assert acme.strategy == "caller" and acme.action.longitudinal == "decelerate"
    assert acme.rules_version == rules_version(RULES_A)
    assert other.strategy == "conservative" and other.action.longitudinal == "stop"
    assert other.rules_version == rules_version(STRICT)


class DownStore(MemoryWindowStore):
    """A store that cannot be reached: every step is decided degraded."""

    async def read(self, key: SessionKey) -> list[StoredStep]:
        raise NotReady("redis is down")


class AppendDownStore(MemoryWindowStore):
    """A store that goes away between the read and the append."""

    async def append(self, key: SessionKey, step: StoredStep, **kwargs: Any) -> AppendResult:
        raise NotReady("redis is down")


@pytest.mark.parametrize("store", [DownStore, AppendDownStore])
async def test_the_degraded_answer_is_decided_on_the_tenants_rules(
    tmp_path: Path, store: type[MemoryWindowStore]
) -> None:
    core = _core(_files(tmp_path), store())
    acme = await core.update("acme", _red(1))
    beta = await core.update("beta", _red(1))
    assert acme.degraded and beta.degraded
    assert _red_reason(acme.decision) == "Red light detected."
    assert acme.decision.rules_version == rules_version(RULES_A)
    assert not beta.decision.violation and beta.decision.rules_version == rules_version(RSS)


# --- reloading -----------------------------------------------------------------------------------------------
async def test_a_reload_puts_a_tenants_edited_file_in_force(tmp_path: Path) -> None:
    files = _files(tmp_path)
    core = _core(files)
    before = (await core.update("acme", _red(1))).decision
    files["acme"].write_text(RULES_A2, encoding="utf-8")
    info = await core.reload_rules()
    acme = (await core.update("acme", _red(2))).decision
    beta = (await core.update("beta", _red(1))).decision
    other = (await core.update("gamma", _red(1))).decision
    assert _red_reason(before) == "Red light detected." and before.rules_version == rules_version(RULES_A)
    assert _red_reason(acme) == "Red light (acme, edited)." and acme.rules_version == rules_version(RULES_A2)
    assert beta.rules_version == rules_version(RSS) and other.rules_version == rules_version(STRICT)
    assert info.version == rules_version(STRICT) and info.source == str(files["default"])
    assert info.tenants == {"acme": rules_version(RULES_A2), "beta": rules_version(RSS)}
    series = {s.labels["version"]: s.value for s in core.metrics.rules_info.collect()[0].samples}
    assert series == {rules_version(t): 1.0 for t in (STRICT, RULES_A2, RSS)}  # acme's old one is gone


async def test_one_bad_tenant_file_rejects_the_whole_reload(tmp_path: Path) -> None:
    files = _files(tmp_path)
    core = _core(files)
    files["default"].write_text(RULES_A, encoding="utf-8")  # valid, but not put in force alone
    files["acme"].write_text(RULES_A2, encoding="utf-8")
    files["beta"].write_text(BAD, encoding="utf-8")
    with pytest.raises(RuleError) as err:
        await core.reload_rules()
    assert err.value.message.startswith(f"{files['beta']}:{BAD.count(chr(10))}:1: unknown predicate")
    assert (await core.rules()).version == rules_version(STRICT)
    assert (await core.rules("acme")).version == rules_version(RULES_A)
    assert (await core.rules("beta")).version == rules_version(RSS)
    assert not (await core.update("beta", _red(1))).decision.violation
    assert core.metrics.rules_reloads.labels("rejected")._value.get() == 1  # type: ignore[attr-defined]
    files["beta"].write_text(RSS, encoding="utf-8")  # fixed: the next reload takes every file
    info = await core.reload_rules()
    assert info.version == rules_version(RULES_A)
    assert info.tenants == {"acme": rules_version(RULES_A2), "beta": rules_version(RSS)}


# --- the logic service's endpoints ---------------------------------------------------------------------------
async def test_the_rest_endpoints_list_each_tenants_rules_and_reload_them(tmp_path: Path) -> None:
    files = _files(tmp_path)
    app = create_app(ServerSettings(), _core(files))
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://logic") as client:
        listed = {
            t: (await client.get(f"/v1/logic/{t}/rules")).json()["version"] for t in ("acme", "beta", "x")
        }
        default = (await client.get("/v1/logic/rules")).json()["version"]
        step = _red(1).model_dump(mode="json", exclude_none=True)
        beta = (await client.post("/v1/logic/beta/sessions/car-1/steps", json=step)).json()["decision"]
        files["acme"].write_text(RULES_A2, encoding="utf-8")
        reloaded = await client.post("/v1/logic/rules:reload")
        acme = (await client.get("/v1/logic/acme/rules")).json()["version"]
        files["acme"].write_text(BAD, encoding="utf-8")
        rejected = await client.post("/v1/logic/rules:reload")
        kept = (await client.get("/v1/logic/acme/rules")).json()["version"]
    assert listed == {"acme": rules_version(RULES_A), "beta": rules_version(RSS), "x": rules_version(STRICT)}
    assert default == rules_version(STRICT)
    assert not beta["violation"] and beta["rules_version"] == rules_version(RSS)
    assert reloaded.status_code == 200
    assert reloaded.json()["version"] == rules_version(STRICT)
    assert reloaded.json()["tenants"] == {"acme": rules_version(RULES_A2), "beta": rules_version(RSS)}
    assert acme == kept == rules_version(RULES_A2)
    assert rejected.status_code == 400 and rejected.json()["error"] == "RuleError"
    assert rejected.json()["detail"].startswith(f"{files['acme']}:")


async def test_the_grpc_service_lists_each_tenants_rules_and_reloads_them(tmp_path: Path) -> None:
    files = _files(tmp_path)
    core = _core(files)
    server, port = create_grpc_server(core, "127.0.0.1:0")
    await server.start()
    try:
        async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub = logic_pb2_grpc.LogicStub(channel)

            async def version(tenant: str) -> str:
                info = await stub.GetRules(logic_pb2.GetTenantRulesRequest(tenant=tenant), timeout=5)
                return rules_from_proto(info).version

            listed = {t: await version(t) for t in ("acme", "beta", "x", "")}
            update = logic_pb2.UpdateRequest(tenant="acme", step=step_to_proto(_red(1)))
            acme = (await stub.Update(update, timeout=5)).decision
            files["beta"].write_text(RULES_A, encoding="utf-8")
            reloaded = reloaded_from_proto(await stub.ReloadRules(logic_pb2.ReloadRulesRequest(), timeout=5))
            beta = await version("beta")
            files["beta"].write_text(BAD, encoding="utf-8")
            with pytest.raises(grpc.aio.AioRpcError) as err:
                await stub.ReloadRules(logic_pb2.ReloadRulesRequest(), timeout=5)
            kept = await version("beta")
    finally:
        await server.stop(None)
        await core.close()
    assert listed == {
        "acme": rules_version(RULES_A),
        "beta": rules_version(RSS),
        "x": rules_version(STRICT),
        "": rules_version(STRICT),
    }
    assert acme.rules_version == rules_version(RULES_A) and acme.violation
    assert reloaded.tenants == {"acme": rules_version(RULES_A), "beta": rules_version(RULES_A)}
    assert reloaded.version == rules_version(STRICT)
    assert beta == kept == rules_version(RULES_A)
    assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
    error = error_from_rpc(err.value)
    assert isinstance(error, RuleError) and error.message.startswith(f"{files['beta']}:")
