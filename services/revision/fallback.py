"""The guaranteed-safe fallback: keep a safe action, else the allowed action closest to it (minimal intervention)."""

from __future__ import annotations

from services.core.domain import Action, DecidedAction, Decision, Step
from services.core.version import SERVER_VERSION
from services.logic.actions import ParsedAction, render_behaviour
from services.logic.engine import Assessment, fallback_action
from services.revision.template import verbalize


def decided(action: Action, text: str | None = None) -> DecidedAction:
    return DecidedAction(
        lateral=action.lateral, longitudinal=action.longitudinal, text=text or render_behaviour(action)
    )


def conservative_decision(step: Step, assessment: Assessment, latency_ms: dict[str, float]) -> Decision:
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
