"""Protobuf <-> domain converters of the perception service: lossless round trips, readable rejections."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from services.core.errors import InvalidInput
from services.perception import PerceptionCore, PerceptionResult
from services.perception.centernet import CenterNetDetector
from services.perception.convert import result_from_proto, result_to_proto
from services.proto_gen.guardad.v1 import perception_pb2

FULL = PerceptionResult.model_validate(
    {
        "entities": [
            {
                "id": "p1",
                "class": "pedestrian",
                "position": [8.0, 1.5],
                "velocity": [-1.0, -0.5],
                "region": "front_center",
                "box": [10.0, 20.0, 30.0, 80.0],
                "score": 0.9,
            },
            {"class": "cyclist", "box": [100.0, 120.0, 180.0, 300.0], "score": 0.45},
            {"class": "truck", "region": "left"},
        ],
        "environment": {"traffic_light": "red", "signs": ["stop"]},
        "traffic_lights": [
            {"box": [300.0, 10.0, 310.0, 40.0], "score": 0.8, "colour": "red"},
            {"box": [500.0, 12.0, 508.0, 35.0], "score": 0.35, "colour": "unknown"},
        ],
        "image_width": 640,
        "image_height": 480,
        "model": "centernet-mobilenetv3 416x320",
        "timings_ms": {"decode": 2.5, "detect": 24.0, "scene": 0.125, "total": 26.625},
    }
)
EMPTY = PerceptionResult.model_validate(
    {
        "entities": [],
        "environment": {},
        "traffic_lights": [],
        "image_width": 32,
        "image_height": 32,
        "model": "fake",
        "timings_ms": {},
    }
)


def _wire(result: PerceptionResult) -> perception_pb2.DetectResponse:
    return perception_pb2.DetectResponse.FromString(result_to_proto(result).SerializeToString())


@pytest.mark.parametrize("result", [FULL, EMPTY], ids=["full", "empty"])
def test_result_round_trip(result: PerceptionResult) -> None:
    assert result_from_proto(_wire(result)) == result


def test_wire_form_uses_the_json_vocabulary() -> None:
    wire = _wire(FULL)
    assert [e.cls for e in wire.entities] == ["pedestrian", "cyclist", "truck"]
    assert wire.entities[0].region == "front_center" and not wire.entities[1].HasField("region")
    assert wire.environment.traffic_light == "red" and list(wire.environment.signs) == ["stop"]
    assert [light.colour for light in wire.traffic_lights] == ["red", "unknown"]
    assert (wire.image_width, wire.image_height) == (640, 480)
    assert dict(wire.timings_ms)["total"] == 26.625
    # An empty environment on the wire means no light, as in the logic service's converters.
    assert result_from_proto(perception_pb2.DetectResponse(image_width=1, image_height=1)).environment == (
        EMPTY.environment
    )


async def test_a_real_result_round_trips(centernet: CenterNetDetector, sample: Callable[[str], Path]) -> None:
    core = PerceptionCore(detector=centernet)
    try:
        result = await core.detect(sample("bus.jpg").read_bytes())
    finally:
        await core.close()
    assert result.entities
    assert result_from_proto(_wire(result)) == result


def test_invalid_wire_results_are_rejected_naming_the_field() -> None:
    bad = result_to_proto(FULL)
    bad.entities[1].cls = "truk"
    with pytest.raises(InvalidInput, match=r"result\.entities\.1\.class: Input should be 'car'"):
        result_from_proto(bad)
    bad = result_to_proto(FULL)
    bad.entities.add(cls="car")  # no position, region or box
    with pytest.raises(InvalidInput, match=r"result\.entities\.3: Value error, an entity needs"):
        result_from_proto(bad)
    bad = result_to_proto(FULL)
    bad.traffic_lights[0].colour = "purple"
    with pytest.raises(InvalidInput, match=r"result\.traffic_lights\.0\.colour"):
        result_from_proto(bad)
    bad = result_to_proto(FULL)
    bad.traffic_lights.add(score=0.5, colour="red")
    with pytest.raises(InvalidInput, match=r"^result\.traffic_lights\.2\.box is required$"):
        result_from_proto(bad)
