"""Requests for the revision tests: a red light (hard: stop or decelerate) with a proposed acceleration."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from services.core import action_space
from services.core.domain import ALL_ACTIONS_MASK, Action, Lateral, Longitudinal, Step, ViolatedConstraint
from services.revision.core import RevisionRequest

STOP_OR_SLOW = action_space.mask_of(
    *(
        Action(lateral=lat, longitudinal=lon)
        for lat in Lateral
        for lon in (Longitudinal.STOP, Longitudinal.DECELERATE)
    )
)
STRAIGHT_ACCELERATE = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.ACCELERATE)
STRAIGHT_STOP = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.STOP)
STRAIGHT_DECELERATE = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.DECELERATE)
RED = ViolatedConstraint(
    constraint="stop_for_red", probability=1.0, hard=True, reason="Red light detected", because=("Red_Light",)
)


def step(seq: int = 2, **fields: Any) -> Step:
    data: dict[str, Any] = {
        "session_id": "car-1",
        "seq": seq,
        "timestamp": seq * 0.5,
        "query": "What should the ego vehicle do next?",
        "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving fast."},
        "environment": {"traffic_light": "red"},
        "entities": [{"class": "pedestrian", "position": [12.0, 3.0]}],
        **fields,
    }
    return Step.model_validate(data)


def request(
    *,
    base: Action | None = STRAIGHT_ACCELERATE,
    hard: int = STOP_OR_SLOW,
    soft: int = ALL_ACTIONS_MASK,
    strategy: Any = None,
    deadline_ms: float | None = None,
    scores: Mapping[int, float] | None = None,
    the_step: Step | None = None,
    observations: tuple[Step, ...] | None = None,
) -> RevisionRequest:
    current = the_step or step()
    return RevisionRequest(
        step=current,
        base=base,
        violated=(RED,),
        hard_allowed=hard,
        soft_allowed=soft,
        observations=observations if observations is not None else (step(1), current),
        strategy=strategy,
        deadline_ms=deadline_ms,
        action_scores=scores,
    )


TURN_LEFT_SLOW_INDEX = Action(lateral=Lateral.TURN_LEFT, longitudinal=Longitudinal.DECELERATE).index
