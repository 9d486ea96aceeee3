"""The wire forms (``guardad.v1`` protobuf, types.proto) of the shared domain types: steps, entities and
decisions, both ways. Every service's gRPC transport and client converts with these, so protobuf never
reaches a service core.

Incoming messages are validated by the same pydantic models as JSON, so both transports accept and reject the
same things; anything invalid raises :class:`InvalidInput` with a message naming the field.
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from services.core.domain import (
    ActionInput,
    DecidedAction,
    Decision,
    Entity,
    RuleSetInfo,
    Step,
    TrafficLight,
    ViolatedConstraint,
)
from services.core.errors import FieldViolation, InvalidInput
from services.proto_gen.guardad.v1 import types_pb2

M = TypeVar("M", bound=BaseModel)


def invalid(exc: ValidationError, what: str) -> InvalidInput:
    """A pydantic validation error as :class:`InvalidInput`, one field violation per error, each named by its
    dotted path under ``what`` (``step.entities.0.class``, as the REST body's ``loc``)."""
    fields = [
        FieldViolation(".".join([what, *(str(p) for p in err["loc"])]), str(err["msg"]))
        for err in exc.errors()
    ]
    problems = "; ".join(f"{f.field}: {f.description}" for f in fields)
    return InvalidInput(f"invalid {what}: {problems}", fields=fields)


def validate(model: type[M], data: dict[str, Any], what: str) -> M:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise invalid(exc, what) from None


def required(message: Any, field: str, where: str) -> None:
    if not message.HasField(field):
        raise InvalidInput.field(f"{where}.{field}", "is required")


def opt(message: Any, field: str) -> Any:
    return getattr(message, field) if message.HasField(field) else None


# --- Step ------------------------------------------------------------------------------------------------------
def step_from_proto(message: types_pb2.Step, *, where: str = "step") -> Step:
    """A wire step as a validated domain :class:`Step`."""
    required(message, "action", where)
    action = message.action
    data: dict[str, Any] = {
        "session_id": message.session_id,
        "seq": message.seq,
        "timestamp": message.timestamp,
        "action": {
            "text": opt(action, "text"),
            "options": dict(action.options) or None,
            "lateral": opt(action, "lateral"),
            "longitudinal": opt(action, "longitudinal"),
        },
        "entities": [entity_data(e) for e in message.entities],
        "environment": {
            "traffic_light": message.environment.traffic_light or TrafficLight.NONE.value,
            "signs": list(message.environment.signs),
        },
        "ego": {
            "speed": opt(message.ego, "speed"),
            "path": [(v.x, v.y) for v in message.ego.path] or None,
            "in_junction": opt(message.ego, "in_junction"),
            "horizon_s": opt(message.ego, "horizon_s"),
            "yaw_rate": opt(message.ego, "yaw_rate"),
        },
        "query": opt(message, "query"),
    }
    return validate(Step, data, where)


def entity_data(message: types_pb2.Entity) -> dict[str, Any]:
    box = message.box
    return {
        "id": opt(message, "id"),
        "class": message.cls,
        "position": (message.position.x, message.position.y) if message.HasField("position") else None,
        "velocity": (message.velocity.x, message.velocity.y) if message.HasField("velocity") else None,
        "region": opt(message, "region"),
        "box": (box.x1, box.y1, box.x2, box.y2) if message.HasField("box") else None,
        "score": opt(message, "score"),
    }


def step_to_proto(step: Step) -> types_pb2.Step:
    message = types_pb2.Step(
        session_id=step.session_id,
        seq=step.seq,
        timestamp=step.timestamp,
        action=_action_input_to_proto(step.action),
        entities=[entity_to_proto(e) for e in step.entities],
        environment=types_pb2.Environment(
            traffic_light=step.environment.traffic_light.value,
            signs=[s.value for s in step.environment.signs],
        ),
        ego=types_pb2.EgoState(
            speed=step.ego.speed,
            path=[types_pb2.Vec2(x=x, y=y) for x, y in step.ego.path or ()],
            in_junction=step.ego.in_junction,
            horizon_s=step.ego.horizon_s,
            yaw_rate=step.ego.yaw_rate,
        ),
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


def entity_to_proto(entity: Entity) -> types_pb2.Entity:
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
        violated=[violated_to_proto(v) for v in decision.violated],
        state=[
            types_pb2.ConstraintState(constraint=s.constraint, probability=s.probability, active=s.active)
            for s in decision.state
        ],
        prompt=decision.prompt,
        latency_ms=decision.latency_ms,
        degraded=decision.degraded,
        rules_version=decision.rules_version,
        server_version=decision.server_version,
    )


def violated_to_proto(v: ViolatedConstraint) -> types_pb2.ViolatedConstraint:
    return types_pb2.ViolatedConstraint(
        constraint=v.constraint,
        probability=v.probability,
        hard=v.hard,
        reason=v.reason,
        because=list(v.because),
    )


def _decided_to_proto(action: DecidedAction) -> types_pb2.DecidedAction:
    return types_pb2.DecidedAction(
        lateral=action.lateral.value, longitudinal=action.longitudinal.value, text=action.text
    )


def _decided_data(message: types_pb2.DecidedAction) -> dict[str, Any]:
    return {"lateral": message.lateral, "longitudinal": message.longitudinal, "text": message.text}


def decision_from_proto(message: types_pb2.Decision, *, where: str = "decision") -> Decision:
    """A wire decision as a validated domain :class:`Decision` (for clients of the API)."""
    required(message, "action", where)
    data: dict[str, Any] = {
        "session_id": message.session_id,
        "seq": message.seq,
        "action": _decided_data(message.action),
        "base_action": _decided_data(message.base_action) if message.HasField("base_action") else None,
        "base_action_error": opt(message, "base_action_error"),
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
        "prompt": opt(message, "prompt"),
        "latency_ms": dict(message.latency_ms),
        "degraded": message.degraded,
        "rules_version": message.rules_version,
        "server_version": message.server_version,
    }
    return validate(Decision, data, where)


# --- rule sets --------------------------------------------------------------------------------------------------
def rules_to_proto(info: RuleSetInfo) -> types_pb2.RuleSetInfo:
    return types_pb2.RuleSetInfo(
        version=info.version,
        source=info.source,
        server_version=info.server_version,
        constraints=[
            types_pb2.ConstraintInfo(
                name=c.name,
                hard=c.hard,
                threshold=c.threshold,
                allowed=list(c.allowed),
                reason=c.reason,
                line=c.line,
            )
            for c in info.constraints
        ],
        formulas=[types_pb2.FormulaInfo(text=f.text, weight=f.weight, line=f.line) for f in info.formulas],
    )


def rules_from_proto(message: types_pb2.RuleSetInfo) -> RuleSetInfo:
    data: dict[str, Any] = {
        "version": message.version,
        "source": message.source,
        "server_version": message.server_version,
        "constraints": [
            {
                "name": c.name,
                "hard": c.hard,
                "threshold": c.threshold,
                "allowed": list(c.allowed),
                "reason": c.reason,
                "line": c.line,
            }
            for c in message.constraints
        ],
        "formulas": [{"text": f.text, "weight": opt(f, "weight"), "line": f.line} for f in message.formulas],
    }
    return validate(RuleSetInfo, data, "rules")
