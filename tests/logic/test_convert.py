"""Protobuf <-> domain converters of the logic service: lossless round trips, readable rejections."""

from __future__ import annotations

import math

import pytest

from services.core.domain import Decision, Step
from services.core.errors import InvalidInput
from services.logic.convert import (
    decision_from_proto,
    decision_to_proto,
    order_from_proto,
    step_from_proto,
    step_to_proto,
    window_entry_from_proto,
    window_entry_to_proto,
)
from services.logic.core import LogicCore, WindowEntry
from services.logic.engine import SafetyLogic
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore
from services.proto_gen.guardad.v1 import logic_pb2, types_pb2

FULL_STEP = Step.model_validate(
    {
        "session_id": "car-1",
        "seq": 7,
        "timestamp": 12.25,
        "action": {
            "text": "B",
            "options": {"A": "Go straight, accelerate.", "B": "Go straight, stop."},
            "lateral": "turn_left",
            "longitudinal": "decelerate",
        },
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
            {"class": "truck", "region": "left"},
            {"class": "car", "box": [0.0, 0.0, 5.0, 5.0]},
        ],
        "environment": {"traffic_light": "red_left_arrow", "signs": ["stop", "no_left_turn"]},
        "ego": {"speed": 3.5, "path": [[0.0, 0.0], [6.0, 0.5], [9.0, 4.0]], "in_junction": True},
        "query": "What should the ego vehicle do?",
    }
)
MINIMAL_STEP = Step.model_validate(
    {"session_id": "s", "seq": 0, "timestamp": 0.0, "action": {"text": "The ego vehicle is going straight."}}
)


@pytest.mark.parametrize("step", [FULL_STEP, MINIMAL_STEP], ids=["full", "minimal"])
def test_step_round_trip(step: Step) -> None:
    wire = types_pb2.Step.FromString(step_to_proto(step).SerializeToString())
    assert step_from_proto(wire) == step


async def _real_decisions() -> list[Decision]:
    core = LogicCore(SafetyLogic.from_settings(LogicSettings()), MemoryWindowStore())
    red = Step.model_validate(
        {
            "session_id": "s",
            "seq": 1,
            "timestamp": 0.0,
            "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving fast."},
            "environment": {"traffic_light": "red"},
        }
    )
    unparseable = red.model_copy(update={"seq": 2, "action": red.action.model_copy(update={"text": "hmm"})})
    try:
        return [(await core.update("t", s)).decision for s in (red, unparseable)]
    finally:
        await core.close()


async def test_decision_round_trip() -> None:
    decisions = await _real_decisions()
    assert decisions[0].violated and decisions[0].state and decisions[0].latency_ms
    assert decisions[1].base_action is None and decisions[1].base_action_error
    degraded = decisions[0].model_copy(update={"degraded": True, "prompt": None})
    for decision in [*decisions, degraded]:
        wire = types_pb2.Decision.FromString(decision_to_proto(decision).SerializeToString())
        assert decision_from_proto(wire) == decision


async def test_window_entry_round_trip() -> None:
    decision = (await _real_decisions())[0]
    entry = WindowEntry(
        seq=1, timestamp=0.5, z=("stop_for_red",), active=("stop_for_red",), tracks=(), decision=decision
    )
    assert window_entry_from_proto(window_entry_to_proto(entry)) == entry


def _wire(**changes: object) -> types_pb2.Step:
    wire = step_to_proto(FULL_STEP)
    for path, value in changes.items():
        target: object = wire
        *parents, leaf = path.split("__")
        for part in parents:
            target = target[int(part)] if part.isdigit() else getattr(target, part)  # type: ignore[index]
        setattr(target, leaf, value)
    return wire


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"entities__0__cls": "truk"}, "step.entities.0.class"),
        ({"entities__1__region": "above"}, "step.entities.1.region"),
        ({"action__lateral": "sideways"}, "step.action.lateral"),
        ({"action__longitudinal": "warp"}, "step.action.longitudinal"),
        ({"environment__traffic_light": "purple"}, "step.environment.traffic_light"),
        ({"session_id": ""}, "step.session_id"),
        ({"timestamp": math.nan}, "step.timestamp"),
        ({"entities__0__score": 1.5}, "step.entities.0.score"),
        ({"ego__speed": -1.0}, "step.ego.speed"),
    ],
)
def test_bad_steps_are_invalid_input_naming_the_field(changes: dict[str, object], field: str) -> None:
    with pytest.raises(InvalidInput, match=field.replace(".", r"\.")):
        step_from_proto(_wire(**changes))


def test_bad_signs_and_rejections_by_the_model() -> None:
    wire = _wire()
    wire.environment.signs.append("go_faster")
    with pytest.raises(InvalidInput, match=r"step\.environment\.signs\.2"):
        step_from_proto(wire)
    wire = _wire()
    wire.action.ClearField("longitudinal")  # lateral without longitudinal
    with pytest.raises(InvalidInput, match=r"step\.action: .*both lateral and longitudinal"):
        step_from_proto(wire)
    wire = _wire()
    wire.entities[1].ClearField("region")  # an entity with no position, region or box
    with pytest.raises(InvalidInput, match=r"step\.entities\.1: .*position, a region or a box"):
        step_from_proto(wire)


def test_a_one_point_ego_path_is_refused_naming_the_field() -> None:
    wire = _wire()
    del wire.ego.path[1:]
    with pytest.raises(InvalidInput, match=r"step\.ego\.path"):
        step_from_proto(wire)
    wire.ego.ClearField("path")  # no path at all: straight ahead
    assert step_from_proto(wire).ego.path is None


def test_missing_required_messages() -> None:
    wire = _wire()
    wire.ClearField("action")
    with pytest.raises(InvalidInput, match=r"step\.action is required"):
        step_from_proto(wire)
    with pytest.raises(InvalidInput, match=r"decision\.action is required"):
        decision_from_proto(types_pb2.Decision(session_id="s"))


def test_bad_decision_strategy() -> None:
    wire = types_pb2.Decision(
        session_id="s",
        seq=1,
        action=types_pb2.DecidedAction(lateral="straight", longitudinal="stop", text="straight, stop"),
        strategy="panic",
    )
    with pytest.raises(InvalidInput, match=r"decision\.strategy"):
        decision_from_proto(wire)


def test_order() -> None:
    assert order_from_proto(logic_pb2.UpdateRequest()) is None
    assert order_from_proto(logic_pb2.UpdateRequest(order=3)) == 3
    for bad in (0, 65):
        with pytest.raises(InvalidInput, match="order must be between 1 and 64"):
            order_from_proto(logic_pb2.UpdateRequest(order=bad))
