"""The guard's orchestration of one decision step, in process: logic assessment, then revision if needed.

This first version keeps each session's window in memory and revises with the conservative strategy; the
logic-state service (Redis windows), the revision service (re-querying the model) and the public transports
build on the same flow.
"""

from __future__ import annotations

import time
from collections import OrderedDict, deque

from services.core.domain import Action, DecidedAction, Decision, Step
from services.core.errors import Conflict
from services.logic.actions import ParsedAction, render_behaviour
from services.logic.engine import Assessment, SafetyLogic, StepRecord, conservative_action
from services.revision.template import verbalize


def decided(action: Action, text: str | None = None) -> DecidedAction:
    return DecidedAction(
        lateral=action.lateral, longitudinal=action.longitudinal, text=text or render_behaviour(action)
    )


def conservative_decision(step: Step, assessment: Assessment, latency_ms: dict[str, float]) -> Decision:
    """The decision when the base action is kept (no violation) or replaced by the most conservative safe one."""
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
        )
    final = conservative_action(assessment)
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
    )


class LocalGuard:
    """Decides steps of many sessions in one process, with bounded in-memory windows (LRU over sessions)."""

    def __init__(self, logic: SafetyLogic, *, max_sessions: int = 10_000) -> None:
        self.logic = logic
        self.window_length = logic.settings.window_length
        self.max_sessions = max_sessions
        self._windows: OrderedDict[str, deque[StepRecord]] = OrderedDict()

    def check(self, step: Step) -> Decision:
        started = time.perf_counter()
        window = self._windows.get(step.session_id)
        if window and step.seq <= window[-1].seq:
            raise Conflict(
                f"session {step.session_id!r}: seq {step.seq} is not after the last step's seq {window[-1].seq}"
            )
        assessment = self.logic.assess(step, list(window) if window else ())
        logic_ms = (time.perf_counter() - started) * 1000.0
        if window is None:
            window = deque(maxlen=self.window_length)
            self._windows[step.session_id] = window
            if len(self._windows) > self.max_sessions:
                self._windows.popitem(last=False)
        self._windows.move_to_end(step.session_id)
        window.append(assessment.record)
        total_ms = (time.perf_counter() - started) * 1000.0
        return conservative_decision(
            step, assessment, {"logic": round(logic_ms, 3), "total": round(total_ms, 3)}
        )
