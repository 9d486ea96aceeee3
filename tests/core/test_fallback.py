"""The guaranteed-safe fallback's shared parts: the safe set (hard & soft, else hard) and the check of a
caller's re-queried answer, which the logic's resubmit path uses (tests/gateway/test_rest.py covers it over
the wire)."""

from __future__ import annotations

from typing import Any

from services.core import action_space
from services.core.domain import ALL_ACTIONS_MASK, Action, ActionInput, Lateral, Longitudinal
from services.core.fallback import caller_answer
from tests.revision.helpers import STOP_OR_SLOW, STRAIGHT_DECELERATE, STRAIGHT_STOP

TURN_LEFT_SLOW = Action(lateral=Lateral.TURN_LEFT, longitudinal=Longitudinal.DECELERATE)
STRAIGHT_ONLY = action_space.mask_of(
    *(a for a in action_space.actions_in(ALL_ACTIONS_MASK) if a.lateral == Lateral.STRAIGHT)
)


def answer(**fields: Any) -> ActionInput:
    return ActionInput.model_validate(fields)


def test_the_safe_set_keeps_soft_constraints_only_where_they_leave_an_action() -> None:
    left_only = action_space.mask_of(TURN_LEFT_SLOW)
    assert action_space.safe_mask(STOP_OR_SLOW, STRAIGHT_ONLY) == STOP_OR_SLOW & STRAIGHT_ONLY
    assert action_space.safe_mask(STOP_OR_SLOW, left_only) == left_only
    assert action_space.safe_mask(left_only, STRAIGHT_ONLY) == left_only  # they conflict: hard only
    assert action_space.safe_mask(0, STRAIGHT_ONLY) == 0


def test_a_caller_answer_is_checked_again() -> None:
    behaviour = "The ego vehicle is turning left. The ego vehicle is driving slowly."
    assert caller_answer(answer(text=behaviour), STOP_OR_SLOW) == TURN_LEFT_SLOW
    structured = answer(lateral="straight", longitudinal="decelerate")
    assert caller_answer(structured, STOP_OR_SLOW) == STRAIGHT_DECELERATE
    assert caller_answer(answer(text="speed up"), STOP_OR_SLOW) is None  # still violating
    assert caller_answer(answer(text="purple monkey dishwasher"), STOP_OR_SLOW) is None  # unparseable
    options = {"A": "The ego vehicle is going straight. The ego vehicle is driving fast.", "B": "Stop now."}
    assert caller_answer(answer(text="B", options=options), STOP_OR_SLOW) == STRAIGHT_STOP
    assert caller_answer(answer(text="stop"), 0) is None  # contradictory hard constraints allow nothing
