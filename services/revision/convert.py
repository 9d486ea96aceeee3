"""Converters between ``guardad.v1`` revision messages and :class:`RevisionRequest` / :class:`RevisionResult`.

Incoming messages are validated as the JSON API validates them (steps by the domain model, violated constraints
and actions by pydantic); anything invalid raises :class:`InvalidInput` naming the field. Both directions are
here, so a remote client of the service converts with the same code as the servicer.
"""

from __future__ import annotations

from typing import Any, get_args

from pydantic import ValidationError

from services.core.domain import ALL_ACTIONS_MASK, Action, Strategy, ViolatedConstraint
from services.core.errors import InvalidInput
from services.core.fallback import decided
from services.core.wire import invalid, step_from_proto, step_to_proto, violated_to_proto
from services.proto_gen.guardad.v1 import revision_pb2, types_pb2
from services.revision.core import RevisionRequest, RevisionResult
from services.revision.settings import RevisionStrategy

STRATEGIES: tuple[str, ...] = get_args(RevisionStrategy)
RESULT_STRATEGIES: tuple[str, ...] = get_args(Strategy)


def _action(lateral: str, longitudinal: str, where: str) -> Action:
    try:
        return Action.model_validate({"lateral": lateral, "longitudinal": longitudinal})
    except ValidationError as exc:
        raise invalid(exc, where) from None


def _violated(message: types_pb2.ViolatedConstraint, where: str) -> ViolatedConstraint:
    data: dict[str, Any] = {
        "constraint": message.constraint,
        "probability": message.probability,
        "hard": message.hard,
        "reason": message.reason,
        "because": list(message.because),
    }
    try:
        return ViolatedConstraint.model_validate(data)
    except ValidationError as exc:
        raise invalid(exc, where) from None


def revise_request_from_proto(message: revision_pb2.ReviseRequest) -> RevisionRequest:
    if not message.HasField("step"):
        raise InvalidInput.field("step", "is required")
    if not message.HasField("hard_allowed"):
        raise InvalidInput.field("hard_allowed", "is required")
    for name in ("hard_allowed", "soft_allowed"):
        if message.HasField(name) and getattr(message, name) > ALL_ACTIONS_MASK:
            raise InvalidInput(f"{name} must be a bitmask of the 20 actions, got {getattr(message, name)}")
    strategy = message.strategy if message.HasField("strategy") else None
    if strategy is not None and strategy not in STRATEGIES:
        raise InvalidInput(f"strategy must be one of {', '.join(STRATEGIES)}, got {strategy!r}")
    return RevisionRequest(
        step=step_from_proto(message.step),
        base=_action(message.base.lateral, message.base.longitudinal, "base")
        if message.HasField("base")
        else None,
        violated=tuple(_violated(v, f"violated.{i}") for i, v in enumerate(message.violated)),
        hard_allowed=message.hard_allowed,
        soft_allowed=message.soft_allowed if message.HasField("soft_allowed") else ALL_ACTIONS_MASK,
        observations=tuple(
            step_from_proto(o, where=f"observations.{i}") for i, o in enumerate(message.observations)
        ),
        strategy=strategy,  # type: ignore[arg-type]  # checked against STRATEGIES above
        deadline_ms=message.deadline_ms if message.HasField("deadline_ms") else None,
        action_scores=dict(message.action_scores) or None,
    )


def revise_request_to_proto(request: RevisionRequest) -> revision_pb2.ReviseRequest:
    for name, mask in (("hard_allowed", request.hard_allowed), ("soft_allowed", request.soft_allowed)):
        if not 0 <= mask <= ALL_ACTIONS_MASK:
            raise InvalidInput(f"{name} must be a bitmask of the 20 actions, got {mask}")
    base = request.base
    return revision_pb2.ReviseRequest(
        step=step_to_proto(request.step),
        base=revision_pb2.BaseAction(lateral=base.lateral.value, longitudinal=base.longitudinal.value)
        if base is not None
        else None,
        violated=[violated_to_proto(v) for v in request.violated],
        hard_allowed=request.hard_allowed,
        soft_allowed=request.soft_allowed,
        observations=[step_to_proto(o) for o in request.observations],
        strategy=request.strategy,
        deadline_ms=request.deadline_ms,
        action_scores=dict(request.action_scores or {}),
    )


def revise_result_to_proto(result: RevisionResult) -> revision_pb2.ReviseResponse:
    return revision_pb2.ReviseResponse(
        action=types_pb2.DecidedAction(
            lateral=result.action.lateral.value,
            longitudinal=result.action.longitudinal.value,
            text=decided(result.action).text,
        ),
        strategy=result.strategy,
        prompt=result.prompt,
        revised=result.revised,
        fallback_reason=result.fallback_reason,
        attempts=result.attempts,
        model_text=result.model_text,
        latency_ms=result.latency_ms,
        prompt_source=result.prompt_source,
        structured_output=result.structured_output,
    )


def revise_result_from_proto(message: revision_pb2.ReviseResponse) -> RevisionResult:
    if not message.HasField("action"):
        raise InvalidInput("response.action is required")
    if message.strategy not in RESULT_STRATEGIES:
        raise InvalidInput(f"response.strategy: unknown strategy {message.strategy!r}")
    source = message.prompt_source if message.HasField("prompt_source") else None
    if source not in (None, "template", "llm"):
        raise InvalidInput(f"response.prompt_source: unknown source {source!r}")
    return RevisionResult(
        action=_action(message.action.lateral, message.action.longitudinal, "response.action"),
        strategy=message.strategy,  # type: ignore[arg-type]  # checked above
        prompt=message.prompt if message.HasField("prompt") else None,
        revised=message.revised,
        fallback_reason=message.fallback_reason if message.HasField("fallback_reason") else None,
        attempts=message.attempts,
        model_text=message.model_text if message.HasField("model_text") else None,
        latency_ms=dict(message.latency_ms),
        prompt_source=source,  # type: ignore[arg-type]  # checked above
        structured_output=message.structured_output if message.HasField("structured_output") else None,
    )
