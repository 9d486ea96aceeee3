"""Converters between the wire types (``guardad.v1`` protobuf) and the perception result (gRPC transport).

Protobuf never reaches the core: the servicer hands the frame bytes to :class:`PerceptionCore` and converts
its :class:`PerceptionResult` with :func:`result_to_proto`. :func:`result_from_proto` is the way back, for
remote clients of the service: it validates with the same pydantic models as the JSON API, and anything
invalid raises :class:`InvalidInput` with a message naming the field.

Entities and the environment use ``guardad.v1.Entity`` / ``Environment`` from ``types.proto``, converted by
the shared :mod:`services.core.wire`.
"""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from services.core.domain import TrafficLight
from services.core.errors import InvalidInput
from services.core.wire import entity_data, entity_to_proto
from services.proto_gen.guardad.v1 import perception_pb2, types_pb2

from .core import PerceptionResult


def _box(box: tuple[float, float, float, float]) -> types_pb2.Box:
    return types_pb2.Box(x1=box[0], y1=box[1], x2=box[2], y2=box[3])


def _box_data(box: types_pb2.Box) -> tuple[float, float, float, float]:
    return (box.x1, box.y1, box.x2, box.y2)


def result_to_proto(result: PerceptionResult) -> perception_pb2.DetectResponse:
    return perception_pb2.DetectResponse(
        entities=[entity_to_proto(e) for e in result.entities],
        environment=types_pb2.Environment(
            traffic_light=result.environment.traffic_light.value,
            signs=[s.value for s in result.environment.signs],
        ),
        traffic_lights=[
            perception_pb2.ObservedLight(box=_box(light.box), score=light.score, colour=light.colour.value)
            for light in result.traffic_lights
        ],
        image_width=result.image_width,
        image_height=result.image_height,
        model=result.model,
        timings_ms=result.timings_ms,
    )


def _light_data(message: perception_pb2.ObservedLight, where: str) -> dict[str, Any]:
    if not message.HasField("box"):
        raise InvalidInput(f"{where}.box is required")
    return {"box": _box_data(message.box), "score": message.score, "colour": message.colour}


def result_from_proto(message: perception_pb2.DetectResponse, *, where: str = "result") -> PerceptionResult:
    """A wire result as a validated :class:`PerceptionResult` (for clients of the service)."""
    data: dict[str, Any] = {
        "entities": [entity_data(e) for e in message.entities],
        "environment": {
            "traffic_light": message.environment.traffic_light or TrafficLight.NONE.value,
            "signs": list(message.environment.signs),
        },
        "traffic_lights": [
            _light_data(light, f"{where}.traffic_lights.{i}")
            for i, light in enumerate(message.traffic_lights)
        ],
        "image_width": message.image_width,
        "image_height": message.image_height,
        "model": message.model,
        "timings_ms": dict(message.timings_ms),
    }
    try:
        return PerceptionResult.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join([where, *(str(p) for p in err['loc'])])}: {err['msg']}" for err in exc.errors()
        )
        raise InvalidInput(f"invalid {where}: {problems}") from None
