"""Converters between the wire types (``guardad.v1`` protobuf) and the domain types, for the gRPC transport.

Protobuf never reaches the core: the servicer converts with these and calls :class:`LogicCore` with domain
objects. Incoming messages are validated by the same pydantic models as JSON, so both transports accept and
reject the same things; anything invalid raises :class:`InvalidInput` with a message naming the field.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from services.core.domain import (
    ActionInput,
    DecidedAction,
    Decision,
    Entity,
    Step,
    TrafficLight,
)
from services.core.errors import InvalidInput
from services.logic.core import LogicResult, Verdict, WindowEntry
from services.proto_gen.guardad.v1 import logic_pb2, types_pb2

MAX_ORDER = 64  # the largest n a request may ask for (as LogicSettings.order allows)

M = TypeVar("M", bound=BaseModel)


def _validate(model: type[M], data: dict[str, Any], what: str) -> M:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join([what, *(str(p) for p in err['loc'])])}: {err['msg']}" for err in exc.errors()
        )
        raise InvalidInput(f"invalid {what}: {problems}") from None


def _required(message: Any, field: str, where: str) -> None:
    if not message.HasField(field):
        raise InvalidInput(f"{where}.{field} is required")


def _opt(message: Any, field: str) -> Any:
    return getattr(message, field) if message.HasField(field) else None


# --- Step ------------------------------------------------------------------------------------------------------
def step_from_proto(message: types_pb2.Step, *, where: str = "step") -> Step:
    """A wire step as a validated domain :class:`Step`."""
    _required(message, "action", where)
    action = message.action
    data: dict[str, Any] = {
        "session_id": message.session_id,
        "seq": message.seq,
        "timestamp": message.timestamp,
        "action": {
            "text": _opt(action, "text"),
            "options": dict(action.options) or None,
            "lateral": _opt(action, "lateral"),
            "longitudinal": _opt(action, "longitudinal"),
        },
        "entities": [_entity_data(e) for e in message.entities],
        "environment": {
            "traffic_light": message.environment.traffic_light or TrafficLight.NONE.value,
            "signs": list(message.environment.signs),
        },
        "ego": {"speed": _opt(message.ego, "speed")},
        "query": _opt(message, "query"),
    }
    return _validate(Step, data, where)


def _entity_data(message: types_pb2.Entity) -> dict[str, Any]:
    box = message.box
    return {
        "id": _opt(message, "id"),
        "class": message.cls,
        "position": (message.position.x, message.position.y) if message.HasField("position") else None,
        "velocity": (message.velocity.x, message.velocity.y) if message.HasField("velocity") else None,
        "region": _opt(message, "region"),
        "box": (box.x1, box.y1, box.x2, box.y2) if message.HasField("box") else None,
        "score": _opt(message, "score"),
    }


def step_to_proto(step: Step) -> types_pb2.Step:
    message = types_pb2.Step(
        session_id=step.session_id,
        seq=step.seq,
        timestamp=step.timestamp,
        action=_action_input_to_proto(step.action),
        entities=[_entity_to_proto(e) for e in step.entities],
        environment=types_pb2.Environment(
            traffic_light=step.environment.traffic_light.value,
            signs=[s.value for s in step.environment.signs],
        ),
        ego=types_pb2.EgoState(speed=step.ego.speed),
        query=step.query,
    )
    return message


def _action_input_to_proto(action: ActionInput) -> types_pb2.ActionInput:
    return types_pb2.ActionInput(
        text=action.text,
        options=action.options,
        lateral=action.lateral.value if action.lateral is not None else None,
        longitudinal=action.longitudinal.value if action.longitudinal is not None else None,
    )


def _entity_to_proto(entity: Entity) -> types_pb2.Entity:
    return types_pb2.Entity(
        id=entity.id,
        cls=entity.cls.value,
        position=types_pb2.Vec2(x=entity.position[0], y=entity.position[1]) if entity.position else None,
        velocity=types_pb2.Vec2(x=entity.velocity[0], y=entity.velocity[1]) if entity.velocity else None,
        region=entity.region.value if entity.region is not None else None,
        box=types_pb2.Box(x1=entity.box[0], y1=entity.box[1], x2=entity.box[2], y2=entity.box[3])
        if entity.box
        else None,
        score=entity.score,
    )


# --- Decision --------------------------------------------------------------------------------------------------
def decision_to_proto(decision: Decision) -> types_pb2.Decision:
    return types_pb2.Decision(
        session_id=decision.session_id,
        seq=decision.seq,
        action=_decided_to_proto(decision.action),
        base_action=_decided_to_proto(decision.base_action) if decision.base_action is not None else None,
        base_action_error=decision.base_action_error,
        violation=decision.violation,
        revised=decision.revised,
        strategy=decision.strategy,
        violated=[
            types_pb2.ViolatedConstraint(
                constraint=v.constraint,
                probability=v.probability,
                hard=v.hard,
                reason=v.reason,
                because=list(v.because),
            )
            for v in decision.violated
        ],
        state=[
            types_pb2.ConstraintState(constraint=s.constraint, probability=s.probability, active=s.active)
            for s in decision.state
        ],
        prompt=decision.prompt,
        latency_ms=decision.latency_ms,
        degraded=decision.degraded,
    )


def _decided_to_proto(action: DecidedAction) -> types_pb2.DecidedAction:
    return types_pb2.DecidedAction(
        lateral=action.lateral.value, longitudinal=action.longitudinal.value, text=action.text
    )


def _decided_data(message: types_pb2.DecidedAction) -> dict[str, Any]:
    return {"lateral": message.lateral, "longitudinal": message.longitudinal, "text": message.text}


def decision_from_proto(message: types_pb2.Decision, *, where: str = "decision") -> Decision:
    """A wire decision as a validated domain :class:`Decision` (for clients of the API)."""
    _required(message, "action", where)
    data: dict[str, Any] = {
        "session_id": message.session_id,
        "seq": message.seq,
        "action": _decided_data(message.action),
        "base_action": _decided_data(message.base_action) if message.HasField("base_action") else None,
        "base_action_error": _opt(message, "base_action_error"),
        "violation": message.violation,
        "revised": message.revised,
        "strategy": message.strategy,
        "violated": [
            {
                "constraint": v.constraint,
                "probability": v.probability,
                "hard": v.hard,
                "reason": v.reason,
                "because": list(v.because),
            }
            for v in message.violated
        ],
        "state": [
            {"constraint": s.constraint, "probability": s.probability, "active": s.active}
            for s in message.state
        ],
        "prompt": _opt(message, "prompt"),
        "latency_ms": dict(message.latency_ms),
        "degraded": message.degraded,
    }
    return _validate(Decision, data, where)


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
    _required(message, "decision", "entry")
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
