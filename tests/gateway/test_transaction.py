"""One transaction order for a violating step, in process and with the logic and revision as remote services:
decide and append (the logic's own, safe decision), revise, then commit the final decision over the stored one.

So an identical retry gets the revised answer without asking the model again, a step that needs no revision is
stored once, and a commit that fails still answers the revised action (the logic's stays stored)."""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import httpx
import pytest

from services.core.domain import Decision
from services.core.errors import NotReady
from services.gateway.core import GatewayCore
from services.logic.core import LogicCore
from services.revision.settings import RevisionSettings
from tests.faults.conftest import gateway, metric, step
from tests.gateway.conftest import SAFE
from tests.revision.fake_openai import FakeOpenAI

Gateway = tuple[httpx.AsyncClient, GatewayCore, str]  # the client, the core, the model's request id


def _violating(seq: int) -> dict[str, Any]:
    return step("car", seq, red=True) | {"options": {"strategy": "reprompt", "deadline_ms": 2000}}


@asynccontextmanager
async def _embedded(fake_openai: FakeOpenAI) -> AsyncIterator[Gateway]:
    revision = RevisionSettings(
        model_url=fake_openai.base_url(f"act{SAFE}", "embedded"), request_timeout_s=2.0
    )
    async with gateway(revision=revision) as (client, core):
        yield client, core, "embedded"


@pytest.fixture(params=["embedded", "remote"])
async def guard(
    request: pytest.FixtureRequest, fake_openai: FakeOpenAI, remote_parts: tuple[str, str]
) -> AsyncIterator[Gateway]:
    if request.param == "embedded":
        async with _embedded(fake_openai) as parts:
            yield parts
        return
    logic_target, revision_target = remote_parts
    async with gateway(logic_target=logic_target, revision_target=revision_target) as (client, core):
        yield client, core, "remote"


async def test_a_retry_of_a_revised_step_gets_the_revised_answer_without_a_second_model_call(
    guard: Gateway, fake_openai: FakeOpenAI
) -> None:
    client, _core, sid = guard
    calls = len(fake_openai.requests(sid))
    first = await client.post("/v1/guard/check", json=_violating(1))
    assert first.status_code == 200, first.text
    revised = first.json()
    assert revised["violation"] and revised["revised"] and revised["strategy"] == "reprompt"
    assert len(fake_openai.requests(sid)) == calls + 1

    again = await client.post("/v1/guard/check", json=_violating(1))
    assert again.status_code == 200, again.text
    replayed = again.json()
    # The committed decision, as stored: the same action, strategy and prompt; the model was not asked again.
    for field in ("action", "revised", "strategy", "prompt", "violated"):
        assert replayed[field] == revised[field], field
    assert len(fake_openai.requests(sid)) == calls + 1


class CommitFails(LogicCore):
    """The real logic core whose store is gone by the time the revised decision is committed."""

    async def commit(self, tenant: str, session_id: str, seq: int, decision: Decision) -> None:
        raise NotReady("the session store is unreachable")


async def test_a_failed_commit_still_answers_the_revised_action_and_a_retry_gets_the_logics(
    fake_openai: FakeOpenAI,
) -> None:
    async with _embedded(fake_openai) as (client, core, _sid):
        assert isinstance(core.logic, LogicCore)
        core.logic = CommitFails(core.logic.logic, core.logic.store, metrics=core.logic.metrics)
        first = await client.post("/v1/guard/check", json=_violating(1))
        assert first.status_code == 200, first.text
        assert first.json()["revised"] and first.json()["strategy"] == "reprompt"
        again = await client.post("/v1/guard/check", json=_violating(1))
        assert again.status_code == 200, again.text
        # What the logic stored: its own decision, safe too (the same hard constraints hold).
        stored = again.json()
        assert stored["violation"] and stored["strategy"] != "reprompt"
        assert stored["action"]["longitudinal"] in ("stop", "decelerate")
        text = (await client.get("/metrics")).text
    assert metric(text, "guardad_commit_failures_total", reason="NOT_READY") == 1


async def test_a_step_without_violation_is_stored_once(fake_openai: FakeOpenAI) -> None:
    async with _embedded(fake_openai) as (client, core, sid):
        assert isinstance(core.logic, LogicCore)
        commits: list[int] = []
        logic = core.logic

        class Counting(LogicCore):
            async def commit(self, tenant: str, session_id: str, seq: int, decision: Decision) -> None:
                commits.append(seq)
                await super().commit(tenant, session_id, seq, decision)

        core.logic = Counting(logic.logic, logic.store, metrics=logic.metrics)
        calls = len(fake_openai.requests(sid))
        ok = await client.post("/v1/guard/check", json=step("car", 1))
        assert ok.status_code == 200 and not ok.json()["violation"]
        assert (await client.post("/v1/guard/check", json=_violating(2))).status_code == 200
    assert commits == [2] and len(fake_openai.requests(sid)) == calls + 1
