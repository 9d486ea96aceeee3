"""Rules reloaded again and again under load (the admin endpoint, windows in Redis so a step awaits between
its start and its decision): no step fails, every decision is wholly one rule set's (its version and its
content agree), both rule sets decide, and a bad file in the middle is rejected without a blip."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

from services.logic.rules import rules_version
from services.logic.settings import DEFAULT_RULES, LogicSettings
from tests.faults.conftest import gateway, step
from tests.redis_server import delete_prefixed, ensure_redis_url, unique_prefix

RULES_A = DEFAULT_RULES.read_text(encoding="utf-8")
RULES_B = RULES_A.replace('"Red light detected."', '"Red light (rule set B)."')
REASON = {rules_version(RULES_A): "Red light detected.", rules_version(RULES_B): "Red light (rule set B)."}
ADMIN = {"authorization": "Bearer admin-key"}
VEHICLES = 8
STEPS = 40
RELOADS = 12


async def test_reloads_under_load_fail_nothing_and_mix_no_decision(tmp_path: Path) -> None:
    path = tmp_path / "rules.mln"
    path.write_text(RULES_A, encoding="utf-8")
    url, prefix = ensure_redis_url(), unique_prefix()
    logic = LogicSettings(store="redis", redis_url=url, redis_prefix=prefix, rules_path=path)
    decisions: list[dict[str, Any]] = []
    statuses: list[int] = []
    reloads: list[tuple[str, int, str]] = []  # (what was written, status, version answered)
    try:
        async with gateway(logic=logic, admin_api_keys="admin-key") as (client, _core):

            async def vehicle(name: str) -> None:
                for seq in range(1, STEPS + 1):
                    r = await client.post("/v1/guard/check", json=step(name, seq, red=seq % 2 == 0))
                    statuses.append(r.status_code)
                    if r.status_code == 200:
                        decisions.append(r.json())

            async def reloader() -> None:
                for i in range(RELOADS):
                    await asyncio.sleep(0.03)
                    if i == RELOADS // 2:
                        written, text = "bad", RULES_B + "\nSolid_Red_Lite => stop_for_red.\n"
                    else:
                        written, text = ("B", RULES_B) if i % 2 == 0 else ("A", RULES_A)
                    path.write_text(text, encoding="utf-8")
                    r = await client.post("/v1/rules:reload", headers=ADMIN)
                    reloads.append((written, r.status_code, r.json().get("version", "")))

            await asyncio.gather(*(vehicle(f"v{i}") for i in range(VEHICLES)), reloader())
            final = (await client.get("/v1/rules", headers={"authorization": "Bearer fault-key"})).json()
    finally:
        await delete_prefixed(url, prefix)

    assert set(statuses) == {200} and len(decisions) == VEHICLES * STEPS
    for written, status, version in reloads:
        if written == "bad":
            assert status == 400
        else:
            assert status == 200 and version == rules_version(RULES_A if written == "A" else RULES_B)
    versions = {d["rules_version"] for d in decisions}
    assert versions == set(REASON), "both rule sets decided steps"
    for d in decisions:
        reasons = {v["reason"] for v in d["violated"] if v["constraint"] == "stop_for_red"}
        if d["violation"]:
            # A decision is one rule set's: the reason (and prompt) are those of the version it reports.
            assert reasons == {REASON[d["rules_version"]]}, d
            assert REASON[d["rules_version"]] in str(d["prompt"])
    assert sum(d["violation"] for d in decisions) == VEHICLES * STEPS // 2
    last = next(w for w, _, _ in reversed(reloads) if w != "bad")
    assert final["version"] == rules_version(RULES_A if last == "A" else RULES_B)
