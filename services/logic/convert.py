"""Converters of the logic service's own messages (logic.proto); the shared types are in
:mod:`services.core.wire`, re-exported here for the logic transport's convenience."""

from __future__ import annotations

from services.core.domain import RulesReloaded, Step
from services.core.errors import InvalidInput
from services.core.wire import (
    decision_from_proto,
    decision_to_proto,
    required,
    rules_from_proto,
    rules_to_proto,
    step_from_proto,
    step_to_proto,
)
from services.logic.core import LogicResult, Verdict, WindowEntry
from services.proto_gen.guardad.v1 import logic_pb2

__all__ = [
    "MAX_ORDER",
    "decision_from_proto",
    "decision_to_proto",
    "order_from_proto",
    "reloaded_from_proto",
    "reloaded_to_proto",
    "step_from_proto",
    "step_to_proto",
    "update_response_from_proto",
    "update_response_to_proto",
    "window_entry_from_proto",
    "window_entry_to_proto",
]

MAX_ORDER = 64  # the largest n a request may ask for (as LogicSettings.order allows)


# --- Logic service messages ------------------------------------------------------------------------------------
def order_from_proto(request: logic_pb2.UpdateRequest) -> int | None:
    if not request.HasField("order"):
        return None
    if not 1 <= request.order <= MAX_ORDER:
        raise InvalidInput(f"order must be between 1 and {MAX_ORDER}, got {request.order}")
    return request.order


def window_entry_to_proto(entry: WindowEntry) -> logic_pb2.WindowEntry:
    return logic_pb2.WindowEntry(
        seq=entry.seq,
        timestamp=entry.timestamp,
        z=list(entry.z),
        active=list(entry.active),
        tracks=list(entry.tracks),
        decision=decision_to_proto(entry.decision),
    )


def window_entry_from_proto(message: logic_pb2.WindowEntry) -> WindowEntry:
    required(message, "decision", "entry")
    return WindowEntry(
        seq=message.seq,
        timestamp=message.timestamp,
        z=tuple(message.z),
        active=tuple(message.active),
        tracks=tuple(message.tracks),
        decision=decision_from_proto(message.decision, where="entry.decision"),
    )


def update_response_to_proto(result: LogicResult) -> logic_pb2.UpdateResponse:
    message = logic_pb2.UpdateResponse(
        decision=decision_to_proto(result.decision), replayed=result.replayed, degraded=result.degraded
    )
    if result.verdict is not None:
        v = result.verdict
        message.hard_allowed, message.soft_allowed = v.hard_allowed, v.soft_allowed
        message.earlier.extend(step_to_proto(Step.model_validate_json(o)) for o in v.earlier)
    return message


def update_response_from_proto(message: logic_pb2.UpdateResponse, step: Step) -> LogicResult:
    decision = decision_from_proto(message.decision)
    verdict = None
    if not message.replayed:
        earlier = tuple(step_from_proto(s, where="earlier").model_dump_json() for s in message.earlier)
        verdict = Verdict(step, decision, message.hard_allowed, message.soft_allowed, earlier)
    return LogicResult(decision, verdict, replayed=message.replayed, degraded=message.degraded)


def reloaded_to_proto(info: RulesReloaded) -> logic_pb2.ReloadRulesResponse:
    return logic_pb2.ReloadRulesResponse(rules=rules_to_proto(info), tenants=info.tenants)


def reloaded_from_proto(message: logic_pb2.ReloadRulesResponse) -> RulesReloaded:
    required(message, "rules", "reload")
    return RulesReloaded(**dict(rules_from_proto(message.rules)), tenants=dict(message.tenants))
