"""The guarantee, as properties: over random safety states (hard/soft masks, base actions, violations,
strategies, scores, deadlines) and adversarial model behaviour (garbage, unsafe and safe answers, errors,
slowness, hanging, adapters that raise or ignore cancellation), the final action lies in hard_allowed — in
hard_allowed & soft_allowed when that is non-empty — and revise() returns within the deadline."""

from __future__ import annotations

import asyncio
import gc
import json
import time
from typing import Any

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.core import action_space
from services.core.actions import render_behaviour
from services.core.domain import ACTION_COUNT, ALL_ACTIONS_MASK, Action, ViolatedConstraint
from services.revision.adapters import ModelAnswer, Requery
from services.revision.core import RevisionCore, RevisionRequest, RevisionResult
from services.revision.openai_chat import ModelError
from services.revision.settings import RevisionSettings
from tests.revision.fake_openai import FakeOpenAI
from tests.revision.helpers import step

SLACK_S = 0.1
REASONS = {
    None,
    "deadline",
    "model_error",
    "model_timeout",
    "still_violating",
    "unparseable",
    "no_model",
    "no_scores",
}

actions = st.integers(0, ACTION_COUNT - 1).map(Action.from_index)
masks = st.integers(1, ALL_ACTIONS_MASK)
violations = st.lists(
    st.builds(
        ViolatedConstraint,
        constraint=st.sampled_from(["stop_for_red", "yield_to_vru", "no_lane_change_left", "keep_distance"]),
        probability=st.floats(0, 1),
        hard=st.booleans(),
        reason=st.text(max_size=40),
        because=st.just(()),
    ),
    max_size=3,
)
scores = st.none() | st.dictionaries(st.integers(0, ACTION_COUNT - 1), st.floats(-50, 50), max_size=6)
answer_texts = st.one_of(
    actions.map(lambda a: a.describe()),
    actions.map(render_behaviour),
    actions.map(lambda a: json.dumps({"action": a.describe()})),
    st.sampled_from(["A", "B", "(C)", "Answer: D", "T"]),
    st.text(max_size=80),
)
behaviours = st.one_of(
    st.tuples(st.just("answer"), answer_texts),
    st.tuples(st.just("error"), st.sampled_from(["timeout", "transport", "http", "invalid_reply"])),
    st.tuples(st.just("sleep"), answer_texts),
    st.tuples(st.just("hang"), st.just("")),
    st.tuples(st.just("stubborn"), st.just("")),
    st.tuples(st.just("crash"), st.just("")),
)


class AdversarialModel:
    """A driving model that follows a script: one behaviour per request (the last one repeats)."""

    def __init__(self, script: list[tuple[str, str]], score_map: dict[int, float] | None) -> None:
        self.script, self.score_map, self.calls = script, score_map, 0

    async def _behave(self, deadline: float) -> str:
        kind, text = self.script[min(self.calls, len(self.script) - 1)]
        self.calls += 1
        if kind == "error":
            raise ModelError(text, "scripted")  # type: ignore[arg-type]
        if kind == "crash":
            raise ValueError("an adapter bug")
        if kind == "sleep":
            await asyncio.sleep(0.01)
        if kind == "hang":
            await asyncio.sleep(3600)
        if kind == "stubborn":
            for _ in range(4):
                try:
                    await asyncio.sleep(0.02)
                except asyncio.CancelledError:
                    pass
            raise ModelError("timeout", "late")
        return text

    async def ask(self, requery: Requery, *, deadline: float) -> ModelAnswer:
        text = await self._behave(deadline)
        return ModelAnswer(text, requery.spec.parse(text), "text", True)

    async def score(self, requery: Requery, *, deadline: float) -> dict[int, float]:
        await self._behave(deadline)
        return dict(self.score_map or {})

    async def close(self) -> None:
        return None


async def _timed_revise(core: RevisionCore, request: RevisionRequest) -> tuple[RevisionResult, float]:
    """``core.revise(request)`` and how long it took; the core is closed afterwards."""
    try:
        # A full collection of this long test process's heap can pause it for a few hundred ms (seen once in
        # CI); collect now so the clock measures revise(), not the test process's garbage.
        gc.collect()
        started = time.monotonic()
        result = await core.revise(request)
        return result, time.monotonic() - started
    finally:
        await core.close()


def _check(request: RevisionRequest, result: RevisionResult, elapsed: float, deadline_ms: float) -> None:
    hard, soft = request.hard_allowed, request.soft_allowed
    required = hard & soft if hard & soft else hard
    assert action_space.allows(hard, result.action), result
    assert action_space.allows(required, result.action), result
    assert elapsed <= deadline_ms / 1000.0 + SLACK_S, f"took {elapsed * 1000:.0f} ms of {deadline_ms:.0f}"
    assert result.revised == (request.base is None or result.action != request.base)
    assert result.fallback_reason in REASONS
    if request.base is not None and action_space.allows(required, request.base):
        assert result.action == request.base and result.strategy == "none"
    if result.strategy == "reprompt":
        assert result.fallback_reason is None and result.model_text is not None and result.attempts >= 1


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    hard=masks,
    soft=st.integers(0, ALL_ACTIONS_MASK),
    base=st.none() | actions,
    violated=violations,
    strategy=st.sampled_from([None, "reprompt", "conservative", "constrained"]),
    action_scores=scores,
    model_scores=scores,
    script=st.lists(behaviours, min_size=1, max_size=4),
    deadline_ms=st.floats(15, 60),
    requeries=st.integers(1, 3),
    answer_format=st.sampled_from(["auto", "action", "choice"]),
)
def test_guarantee_with_adversarial_adapters(
    hard: int,
    soft: int,
    base: Action | None,
    violated: list[ViolatedConstraint],
    strategy: Any,
    action_scores: dict[int, float] | None,
    model_scores: dict[int, float] | None,
    script: list[tuple[str, str]],
    deadline_ms: float,
    requeries: int,
    answer_format: Any,
) -> None:
    request = RevisionRequest(
        step=step(),
        base=base,
        violated=tuple(violated),
        hard_allowed=hard,
        soft_allowed=soft,
        observations=(step(1),),
        strategy=strategy,
        deadline_ms=deadline_ms,
        action_scores=action_scores,
    )

    core = RevisionCore(
        RevisionSettings(max_requeries=requeries, answer_format=answer_format),
        model=AdversarialModel(script, model_scores),
    )
    result, elapsed = asyncio.run(_timed_revise(core, request))
    _check(request, result, elapsed, deadline_ms)


http_behaviours = st.one_of(
    st.integers(0, ACTION_COUNT - 1).map(lambda i: f"act{i}"),
    st.integers(0, ACTION_COUNT - 1).map(lambda i: f"plain{i}"),
    st.integers(0, ACTION_COUNT - 1).map(lambda i: f"reject{i}"),
    st.sampled_from(
        ["letterA", "letterC", "lpB", "garbage", "empty", "null", "nojson", "e500", "e400", "hang"]
    ),
    st.integers(0, ACTION_COUNT - 1).map(lambda i: f"slow30_{i}"),
)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    hard=masks,
    soft=st.integers(0, ALL_ACTIONS_MASK),
    base=st.none() | actions,
    strategy=st.sampled_from([None, "constrained"]),
    script=st.lists(http_behaviours, min_size=1, max_size=3),
    deadline_ms=st.floats(60, 150),
)
def test_guarantee_over_http(
    fake_openai: FakeOpenAI,
    hard: int,
    soft: int,
    base: Action | None,
    strategy: Any,
    script: list[str],
    deadline_ms: float,
) -> None:
    request = RevisionRequest(
        step=step(),
        base=base,
        violated=(),
        hard_allowed=hard,
        soft_allowed=soft,
        observations=(),
        strategy=strategy,
        deadline_ms=deadline_ms,
    )

    core = RevisionCore.from_settings(RevisionSettings(model_url=fake_openai.base_url(",".join(script))))
    result, elapsed = asyncio.run(_timed_revise(core, request))
    _check(request, result, elapsed, deadline_ms)
