"""The revision core without a model: minimal intervention, the conservative and constrained strategies, the
guarantee's edge cases and input validation (the caller's re-queried answer: tests/core/test_fallback.py)."""

from __future__ import annotations

import pytest

from services.core import action_space
from services.core.domain import ALL_ACTIONS_MASK, Action, Lateral, Longitudinal
from services.core.errors import InvalidInput
from services.core.template import verbalize
from services.revision.core import EMERGENCY_ACTION, RevisionCore
from services.revision.prompts import LLMPromptGenerator, TemplatePromptGenerator
from services.revision.settings import RevisionSettings
from tests.revision.helpers import (
    RED,
    STOP_OR_SLOW,
    STRAIGHT_ACCELERATE,
    STRAIGHT_DECELERATE,
    STRAIGHT_STOP,
    request,
    step,
)

TURN_LEFT_SLOW = Action(lateral=Lateral.TURN_LEFT, longitudinal=Longitudinal.DECELERATE)


@pytest.fixture
async def core() -> RevisionCore:
    return RevisionCore(RevisionSettings())


async def test_an_allowed_base_action_is_returned_unchanged(core: RevisionCore) -> None:
    result = await core.revise(request(base=STRAIGHT_STOP))
    assert result.action == STRAIGHT_STOP and result.strategy == "none"
    assert not result.revised and result.prompt is None and result.attempts == 0


async def test_conservative(core: RevisionCore) -> None:
    result = await core.revise(request(strategy="conservative"))
    assert result.action == STRAIGHT_STOP and result.strategy == "conservative"
    assert result.revised and result.fallback_reason is None
    assert result.prompt == verbalize((RED,), STOP_OR_SLOW)
    kept_lateral = await core.revise(
        request(
            base=Action(lateral=Lateral.TURN_LEFT, longitudinal=Longitudinal.KEEP), strategy="conservative"
        )
    )
    assert kept_lateral.action == Action(lateral=Lateral.TURN_LEFT, longitudinal=Longitudinal.STOP)


async def test_constrained_takes_the_best_allowed_score(core: RevisionCore) -> None:
    scores = {STRAIGHT_ACCELERATE.index: 9.0, TURN_LEFT_SLOW.index: 2.0, STRAIGHT_DECELERATE.index: 1.0}
    result = await core.revise(request(strategy="constrained", scores=scores))
    assert result.action == TURN_LEFT_SLOW and result.strategy == "constrained"
    assert result.fallback_reason is None
    tie = await core.revise(
        request(strategy="constrained", scores={STRAIGHT_DECELERATE.index: 1.0, STRAIGHT_STOP.index: 1.0})
    )
    assert tie.action == STRAIGHT_STOP  # ties go to the more conservative speed


async def test_constrained_without_scores_is_conservative(core: RevisionCore) -> None:
    most_conservative = RevisionCore(RevisionSettings(fallback="most_conservative"))
    for scores in (None, {STRAIGHT_ACCELERATE.index: 5.0}):  # none given / none for an allowed action
        result = await core.revise(request(strategy="constrained", scores=scores))
        # the guaranteed-safe fallback: by default the allowed action closest to "straight, accelerate"
        assert result.action == STRAIGHT_DECELERATE and result.strategy == "conservative"
        assert result.fallback_reason == "no_scores"
        stopped = await most_conservative.revise(request(strategy="constrained", scores=scores))
        assert stopped.action == STRAIGHT_STOP and stopped.strategy == "conservative"
        assert stopped.fallback_reason == "no_scores"


async def test_reprompt_without_a_model_leaves_the_requery_to_the_caller(core: RevisionCore) -> None:
    result = await core.revise(request())
    assert result.strategy == "conservative" and result.action == STRAIGHT_DECELERATE  # closest allowed
    assert result.fallback_reason == "no_model" and result.attempts == 0
    assert result.prompt == verbalize((RED,), STOP_OR_SLOW) and result.prompt_source == "template"
    scored = await core.revise(request(scores={TURN_LEFT_SLOW.index: 1.0}))
    assert scored.strategy == "constrained" and scored.action == TURN_LEFT_SLOW
    assert scored.fallback_reason == "no_model"


async def test_unparseable_base_action(core: RevisionCore) -> None:
    garbled = step(action={"text": "purple monkey dishwasher"})
    result = await core.revise(request(base=None, the_step=garbled, strategy="conservative"))
    assert result.action == STRAIGHT_STOP and result.revised
    assert result.prompt is not None and result.prompt.startswith(
        "The previous answer could not be understood"
    )


async def test_soft_constraints_are_dropped_only_when_they_conflict(core: RevisionCore) -> None:
    straight_only = action_space.mask_of(
        *(a for a in action_space.actions_in(ALL_ACTIONS_MASK) if a.lateral == "straight")
    )
    left_only = action_space.mask_of(TURN_LEFT_SLOW)
    both = await core.revise(request(strategy="conservative", soft=straight_only))
    assert both.action == STRAIGHT_STOP
    soft_wins = await core.revise(request(strategy="conservative", soft=left_only))
    assert soft_wins.action == TURN_LEFT_SLOW  # hard & soft is non-empty: the soft constraint holds too
    conflict = await core.revise(request(strategy="conservative", hard=left_only, soft=straight_only))
    assert conflict.action == TURN_LEFT_SLOW  # hard & soft is empty: hard only


async def test_contradictory_hard_constraints_stop(core: RevisionCore) -> None:
    result = await core.revise(request(hard=0))
    assert result.action == EMERGENCY_ACTION and result.fallback_reason == "no_allowed_action"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"hard": 1 << 20}, "hard_allowed must be a bitmask"),
        ({"soft": -1}, "soft_allowed must be a bitmask"),
        ({"scores": {20: 1.0}}, "action index 20"),
        ({"scores": {3: float("nan")}}, "not a finite number"),
        ({"deadline_ms": 0.0}, "deadline_ms must be a positive number"),
        ({"strategy": "yolo"}, "strategy must be one of"),
    ],
)
async def test_invalid_requests(core: RevisionCore, kwargs: dict[str, object], message: str) -> None:
    with pytest.raises(InvalidInput, match=message):
        await core.revise(request(**kwargs))  # type: ignore[arg-type]


async def test_from_settings() -> None:
    bare = RevisionCore.from_settings(RevisionSettings())
    assert bare.model is None and isinstance(bare.prompts, TemplatePromptGenerator)
    assert await bare.ready()
    no_url = RevisionCore.from_settings(RevisionSettings(prompt_generator="llm"))
    assert isinstance(no_url.prompts, TemplatePromptGenerator)
    llm = RevisionCore.from_settings(
        RevisionSettings(
            prompt_generator="llm", model_url="http://127.0.0.1:9/v1", prompt_model_name="writer"
        )
    )
    assert llm.model is not None and isinstance(llm.prompts, LLMPromptGenerator)
    assert llm.prompts.endpoint.url == "http://127.0.0.1:9/v1/chat/completions"
    assert llm.prompts.endpoint.model == "writer"
    for c in (bare, no_url, llm):
        await c.close()
