"""The guaranteed-safe fallback: keep a safe action, else the allowed action closest to it (minimal intervention)."""

from __future__ import annotations

from typing import Protocol

from services.core import action_space
from services.core.actions import ParsedAction, Unparseable, parse_action, render_behaviour
from services.core.domain import (
    Action,
    ActionInput,
    ConstraintState,
    DecidedAction,
    Decision,
    Step,
    ViolatedConstraint,
)
from services.core.template import verbalize
from services.core.version import SERVER_VERSION


class Assessed(Protocol):
    """What the fallback needs of the logic's verdict on a step (``services.logic.engine.Assessment``)."""

    @property
    def base(self) -> ParsedAction | Unparseable: ...

    @property
    def violation(self) -> bool: ...

    @property
    def violated(self) -> tuple[ViolatedConstraint, ...]: ...

    @property
    def state(self) -> tuple[ConstraintState, ...]: ...

    @property
    def rules_version(self) -> str: ...

    @property
    def safe_mask(self) -> int: ...


def fallback_action(assessment: Assessed) -> Action:
    """The allowed action closest to the proposal (minimal intervention) that satisfies every active hard
    constraint, and the soft ones where possible; the most conservative one when the proposal is unparseable."""
    base = assessment.base.action if isinstance(assessment.base, ParsedAction) else None
    return action_space.closest_allowed(assessment.safe_mask, base)


def decided(action: Action, text: str | None = None) -> DecidedAction:
    return DecidedAction(
        lateral=action.lateral, longitudinal=action.longitudinal, text=text or render_behaviour(action)
    )


def caller_answer(answer: ActionInput, safe_mask: int) -> Action | None:
    """Caller-side re-query: the action of the caller's own revised answer (text, an option letter of the
    step's options, or structured) when it is readable and ``safe_mask`` allows it (see
    :func:`services.core.action_space.safe_mask`); None when it is not, and the safe answer already given stands."""
    parsed = parse_action(answer)
    if isinstance(parsed, ParsedAction) and action_space.allows(safe_mask, parsed.action):
        return parsed.action
    return None


def conservative_decision(step: Step, assessment: Assessed, latency_ms: dict[str, float]) -> Decision:
    """The decision when the base action is kept (no violation) or replaced by the closest safe one."""
    base = assessment.base
    base_action = decided(base.action, step.action.text) if isinstance(base, ParsedAction) else None
    if not assessment.violation:
        assert base_action is not None
        return Decision(
            session_id=step.session_id,
            seq=step.seq,
            action=base_action,
            base_action=base_action,
            violation=False,
            revised=False,
            strategy="none",
            violated=(),
            state=assessment.state,
            prompt=None,
            latency_ms=latency_ms,
            rules_version=assessment.rules_version,
            server_version=SERVER_VERSION,
        )
    final = fallback_action(assessment)
    error = None if isinstance(base, ParsedAction) else base.reason
    return Decision(
        session_id=step.session_id,
        seq=step.seq,
        action=decided(final),
        base_action=base_action,
        base_action_error=error,
        violation=True,
        revised=base_action is None or final != base.action,  # type: ignore[union-attr]
        strategy="conservative",
        violated=assessment.violated,
        state=assessment.state,
        prompt=verbalize(assessment.violated, assessment.safe_mask, unparseable=error),
        latency_ms=latency_ms,
        rules_version=assessment.rules_version,
        server_version=SERVER_VERSION,
    )
