"""Requests out and answers in, for both transports: a step in the REST API's JSON shape becomes the REST body
or the ``guardad.v1`` message, and an answer becomes the client's dataclasses.

The client does not validate steps (the server does, the same way over both transports, and answers
:class:`~guardad_client.errors.InvalidInput` naming the field); over gRPC it can only refuse what has no place
in the message (an unknown key, a value of the wrong type), with the same error class.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping
from typing import Any, Literal, Protocol

from guardad_client._proto.guardad.v1 import gateway_pb2, types_pb2
from guardad_client._types import BatchItem, CheckResponse, ConstraintState, DecidedAction, ViolatedConstraint
from guardad_client.errors import InvalidInput

FrameFormat = Literal["jpeg", "png"]
#: The per-request overrides a step may carry (``options`` of the API).
OPTION_NAMES = ("n", "k", "strategy", "deadline_ms", "model", "resubmit")


class _Dumpable(Protocol):
    """A pydantic model (the server's own ``Step`` or ``CheckOptions``, for callers that have them)."""

    def model_dump(self, *, mode: str, by_alias: bool, exclude_none: bool) -> dict[str, Any]: ...


StepLike = Mapping[str, Any] | _Dumpable
OptionsLike = Mapping[str, Any] | _Dumpable | None


def _as_dict(value: Mapping[str, Any] | _Dumpable) -> dict[str, Any]:
    if isinstance(value, Mapping):
        return dict(value)
    return value.model_dump(mode="json", by_alias=True, exclude_none=True)


def step_data(step: StepLike) -> dict[str, Any]:
    """A step as the REST API's JSON object."""
    return _as_dict(step)


def options_data(options: OptionsLike) -> dict[str, Any]:
    """The options that differ from the server's defaults (None and a false ``resubmit`` are left out)."""
    if options is None:
        return {}
    data = {k: v for k, v in _as_dict(options).items() if v is not None}
    unknown = sorted(set(data) - set(OPTION_NAMES))
    if unknown:
        raise InvalidInput.field(f"options.{unknown[0]}", "is not an option", f"unknown options: {unknown}")
    if not data.get("resubmit", True):
        del data["resubmit"]
    return data


def rest_body(
    step: StepLike, frame: bytes | None = None, fmt: FrameFormat = "jpeg", options: OptionsLike = None
) -> dict[str, Any]:
    """The body of ``POST /v1/guard/check`` (and one item of a batch). A step may carry its ``frame`` and
    ``options`` as the body does; the arguments, when given, take their place."""
    body = step_data(step)
    if frame is not None:
        body["frame"] = {f"{fmt}_b64": base64.b64encode(frame).decode()}
    opts = options_data(options if options is not None else body.pop("options", None))
    if opts:
        body["options"] = opts
    else:
        body.pop("options", None)
    return body


def _frame_bytes(frame: Any) -> tuple[bytes, FrameFormat]:
    """A body's ``{"jpeg_b64": ...}`` or ``{"png_b64": ...}`` as the bytes and their format."""
    if isinstance(frame, Mapping) and len(frame) == 1:
        ((key, encoded),) = frame.items()
        if key in ("jpeg_b64", "png_b64") and isinstance(encoded, str):
            try:
                return base64.b64decode(encoded, validate=True), "png" if key == "png_b64" else "jpeg"
            except ValueError as exc:
                raise InvalidInput.field("frame", f"is not valid base64 ({exc})") from None
    raise InvalidInput.field("frame", "is either {'jpeg_b64': ...} or {'png_b64': ...}")


# The keys each object of a step may have (the REST API's), so that one without a place in the message is refused
# by name rather than dropped.
_STEP_KEYS = frozenset(
    {"session_id", "seq", "timestamp", "action", "entities", "environment", "ego", "query"}
)
_ACTION_KEYS = frozenset({"text", "options", "lateral", "longitudinal"})
_ENTITY_KEYS = frozenset({"id", "class", "position", "velocity", "region", "box", "score"})
_ENVIRONMENT_KEYS = frozenset({"traffic_light", "signs"})
_EGO_KEYS = frozenset({"speed", "path", "in_junction", "horizon_s", "yaw_rate"})


def _given(data: Any, keys: frozenset[str], where: str) -> dict[str, Any]:
    """The object's keys that are set (null is "not given", as in the JSON API); an unknown one is refused."""
    if not isinstance(data, Mapping):
        raise InvalidInput.field(where, "is not an object")
    unknown = sorted(set(data) - keys)
    if unknown:
        raise InvalidInput.field(
            f"{where}.{unknown[0]}", "is not a field", f"{where}: unknown fields {unknown}"
        )
    return {k: v for k, v in data.items() if v is not None}


def _vec2(value: Any, where: str) -> types_pb2.Vec2:
    # The JSON API writes points as [x, y]; the message has Vec2 {x, y}.
    if not isinstance(value, list | tuple) or len(value) != 2:
        raise InvalidInput.field(where, "is not a point [x, y]")
    return types_pb2.Vec2(x=value[0], y=value[1])


def _entity(data: Any, where: str) -> types_pb2.Entity:
    e = _given(data, _ENTITY_KEYS, where)
    if "class" in e:
        e["cls"] = e.pop("class")
    for name in ("position", "velocity"):
        if name in e:
            e[name] = _vec2(e[name], f"{where}.{name}")
    if "box" in e:
        box = e["box"]
        if not isinstance(box, list | tuple) or len(box) != 4:
            raise InvalidInput.field(f"{where}.box", "is not a box [x1, y1, x2, y2]")
        e["box"] = types_pb2.Box(x1=box[0], y1=box[1], x2=box[2], y2=box[3])
    return types_pb2.Entity(**e)


def _step_message(data: Mapping[str, Any]) -> types_pb2.Step:
    """The ``guardad.v1.Step`` of a step in the JSON API's shape (checked for shape only: the server validates)."""
    step = _given(data, _STEP_KEYS, "step")
    if "action" in step:
        step["action"] = types_pb2.ActionInput(**_given(step["action"], _ACTION_KEYS, "step.action"))
    if "entities" in step:
        step["entities"] = [_entity(e, f"step.entities.{i}") for i, e in enumerate(step["entities"])]
    if "environment" in step:
        step["environment"] = types_pb2.Environment(
            **_given(step["environment"], _ENVIRONMENT_KEYS, "step.environment")
        )
    if "ego" in step:
        ego = _given(step["ego"], _EGO_KEYS, "step.ego")
        if "path" in ego:
            ego["path"] = [_vec2(p, f"step.ego.path.{i}") for i, p in enumerate(ego["path"])]
        step["ego"] = types_pb2.EgoState(**ego)
    return types_pb2.Step(**step)


def grpc_request(
    step: StepLike, frame: bytes | None = None, fmt: FrameFormat = "jpeg", options: OptionsLike = None
) -> gateway_pb2.CheckRequest:
    """The ``guardad.v1.CheckRequest`` of a step, its frame and options (given, or carried by the step as in
    a REST body)."""
    data = step_data(step)
    sent_frame, sent_options = data.pop("frame", None), data.pop("options", None)
    try:
        message = gateway_pb2.CheckRequest(step=_step_message(data))
    except (TypeError, ValueError) as exc:  # protobuf's own: a value of the wrong type
        raise InvalidInput(f"invalid step: {exc}") from None
    if frame is None and sent_frame is not None:
        frame, fmt = _frame_bytes(sent_frame)
    if frame is not None:
        setattr(message.frame, fmt, frame)
    if options is None:
        options = sent_options
    for name, value in options_data(options).items():
        try:
            setattr(message.options, name, value)
        except (TypeError, ValueError) as exc:
            raise InvalidInput.field(f"options.{name}", str(exc)) from None
    return message


def _decided(message: types_pb2.DecidedAction) -> DecidedAction:
    return DecidedAction(message.lateral, message.longitudinal, message.text)


def response(message: gateway_pb2.CheckResponse) -> CheckResponse:
    """A ``guardad.v1.CheckResponse`` as the client's :class:`CheckResponse`."""
    d = message.decision
    return CheckResponse(
        session_id=d.session_id,
        seq=d.seq,
        action=_decided(d.action),
        base_action=_decided(d.base_action) if d.HasField("base_action") else None,
        base_action_error=d.base_action_error if d.HasField("base_action_error") else None,
        violation=d.violation,
        revised=d.revised,
        strategy=d.strategy,
        violated=tuple(
            ViolatedConstraint(v.constraint, v.probability, v.hard, v.reason, tuple(v.because))
            for v in d.violated
        ),
        state=tuple(ConstraintState(s.constraint, s.probability, s.active) for s in d.state),
        prompt=d.prompt if d.HasField("prompt") else None,
        latency_ms=dict(d.latency_ms),
        degraded=d.degraded,
        rules_version=d.rules_version,
        server_version=d.server_version,
        trace_id=message.trace_id,
    )


def batch_item(message: gateway_pb2.BatchItem) -> BatchItem:
    """One item of a ``CheckBatchResponse``."""
    if message.HasField("response"):
        return BatchItem(response(message.response), status=message.status or 200)
    return BatchItem(None, message.error or None, message.status, message.detail or None)
