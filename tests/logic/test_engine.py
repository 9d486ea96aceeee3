"""The safety-logic core end to end on single steps and short windows."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.core import action_space
from services.core.domain import LATERALS, LONGITUDINALS, Action, Step
from services.core.errors import TooLarge
from services.core.fallback import conservative_decision
from services.logic.engine import SafetyLogic, StepRecord
from services.logic.rules import parse_rules
from services.logic.settings import LogicSettings

RULES = """
constraint yield_to_vru hard : Stop v Decelerate "VRU ahead."
constraint stop_for_red hard : Stop v Decelerate "Red light detected."
1.2  Front_Vru_Crossing => yield_to_vru
Solid_Red_Light => stop_for_red.
2.0  Z@-1(z) => Zhat(z)
-1.5 Zhat(z)
"""


def _step(seq: int, *, action: dict[str, object] | None = None, **fields: object) -> Step:
    return Step.model_validate(
        {
            "session_id": "s",
            "seq": seq,
            "timestamp": seq * 0.5,
            "action": action or {"lateral": "straight", "longitudinal": "accelerate"},
            **fields,
        }
    )


PED = {"class": "pedestrian", "position": [12.0, 3.0], "velocity": [-5.0, -1.0]}


class _Session:
    """Decides successive steps of one session with the logic and the conservative fallback, no store."""

    def __init__(self, logic: SafetyLogic) -> None:
        self.logic, self.history = logic, []  # type: list[StepRecord]

    def check(self, step: Step):  # type: ignore[no-untyped-def]
        assessment = self.logic.assess(step, self.history)
        self.history.append(assessment.record)
        return conservative_decision(step, assessment, {})


def _logic(order: int = 4, **kw: object) -> SafetyLogic:
    return SafetyLogic(parse_rules(RULES), LogicSettings(order=order, **kw))  # type: ignore[arg-type]


def test_groundings_are_counted_per_entity() -> None:
    logic = _logic()
    one = logic.assess(_step(1, entities=[{**PED, "id": "a"}]))
    two = logic.assess(_step(1, entities=[{**PED, "id": "a"}, {**PED, "id": "b"}]))
    i = logic.constraint_names.index("yield_to_vru")
    assert one.marginals[i] == pytest.approx(1 / (1 + math.exp(-(1.2 - 1.5))))
    assert two.marginals[i] == pytest.approx(1 / (1 + math.exp(-(2.4 - 1.5))))
    assert not one.active[i] and two.active[i]
    (v,) = two.violated
    assert v.constraint == "yield_to_vru" and set(v.because) == {
        "Front_Vru_Crossing(a)",
        "Front_Vru_Crossing(b)",
    }
    assert two.record.z == ("yield_to_vru",)


def test_order_one_ignores_history_and_order_two_uses_it() -> None:
    logic_red = _logic()
    first = logic_red.assess(_step(1, environment={"traffic_light": "red"}))
    assert first.record.z == ("stop_for_red",) and first.violation
    after = _step(2)
    for order, expect in ((1, False), (2, True)):
        assessment = _logic(order).assess(after, [first.record])
        i = _logic().constraint_names.index("stop_for_red")
        assert assessment.active[i] is expect, order
        assert assessment.marginals[i] == pytest.approx(
            1 / (1 + math.exp(-(2.0 - 1.5))) if expect else 1 / (1 + math.exp(1.5))
        )


def test_unparseable_action_is_a_violation_never_a_guess() -> None:
    logic = _logic()
    assessment = logic.assess(_step(1, action={"text": "banana"}, environment={"traffic_light": "red"}))
    assert assessment.violation
    guard = _Session(logic)
    decision = guard.check(_step(1, action={"text": "banana"}))
    assert decision.base_action is None and decision.base_action_error
    assert decision.violation and decision.revised and decision.strategy == "conservative"
    assert decision.action.longitudinal == "stop"
    assert decision.prompt is not None and "could not be understood" in decision.prompt


def test_safe_action_passes_unchanged() -> None:
    guard = _Session(_logic())
    decision = guard.check(
        _step(
            1,
            action={"text": "The ego vehicle is going straight. The ego vehicle is driving slowly."},
            environment={"traffic_light": "red"},
        )
    )
    assert not decision.violation and not decision.revised and decision.strategy == "none"
    assert decision.action == decision.base_action and decision.action.longitudinal == "decelerate"
    assert {s.constraint for s in decision.state if s.active} == {"stop_for_red"}


def test_predicate_subsets() -> None:
    step = _step(1, entities=[{**PED, "id": "a"}, {**PED, "id": "b"}], environment={"traffic_light": "red"})
    ego_static = _logic(predicate_subset="ego_static").assess(step)
    participants = _logic(predicate_subset="participants").assess(step)
    assert {v.constraint for v in ego_static.violated} == {"stop_for_red"}
    assert {v.constraint for v in participants.violated} == {"yield_to_vru"}


def test_motion_from_successive_positions_of_the_same_id() -> None:
    logic = _logic()
    walker = {"id": "w", "class": "pedestrian"}
    first = logic.assess(_step(1, entities=[{**walker, "position": [12.0, 3.6]}]))
    second = logic.assess(_step(2, entities=[{**walker, "position": [12.0, 3.0]}]), [first.record])
    (obs,) = second.record.entities
    from services.logic import vocabulary as vocab

    assert obs.cues & vocab.CUE_BIT["crossing_left_to_right"]
    assert not first.record.entities[0].cues & vocab.CUE_BIT["crossing"]


def test_entity_limit() -> None:
    with pytest.raises(TooLarge, match="limit is 2"):
        _logic(max_entities=2).assess(_step(1, entities=[PED, PED, PED]))


def test_record_round_trips_through_bytes() -> None:
    a = _logic().assess(
        _step(1, entities=[{**PED, "id": "a", "box": [1, 2, 3, 4]}], environment={"traffic_light": "red"})
    )
    assert StepRecord.from_bytes(a.record.to_bytes()) == a.record
    assert a.record.turn is None and b'"w"' not in a.record.to_bytes()  # records without a yaw rate unchanged


def test_record_keeps_the_ego_turn_of_a_step_with_a_yaw_rate() -> None:
    turning = _logic().assess(_step(1, entities=[PED], ego={"speed": 8.0, "yaw_rate": -0.25}))
    assert turning.record.turn == (8.0, -0.25)
    assert StepRecord.from_bytes(turning.record.to_bytes()) == turning.record


def test_most_conservative_keeps_lateral_when_allowed() -> None:
    mask = action_space.mask_of(
        *(
            Action(lateral=lat, longitudinal=lon)
            for lat in LATERALS
            for lon in LONGITUDINALS
            if lon != "accelerate"
        )
    )
    base = Action(lateral="turn_left", longitudinal="accelerate")
    assert action_space.most_conservative(mask, base) == Action(lateral="turn_left", longitudinal="stop")
    only_right = action_space.mask_of(Action(lateral="turn_right", longitudinal="keep"))
    assert action_space.most_conservative(only_right, base) == Action(
        lateral="turn_right", longitudinal="keep"
    )


# --- properties over random scenes with the shipped rule set ---------------------------------------------

_entity = st.fixed_dictionaries(
    {
        "class": st.sampled_from(["car", "truck", "pedestrian", "cyclist", "bus", "motorcycle"]),
        "position": st.tuples(st.floats(-30, 60), st.floats(-12, 12)),
        "velocity": st.tuples(st.floats(-15, 15), st.floats(-3, 3)),
        "id": st.sampled_from(["a", "b", "c", "d", "e"]),
    }
)
_step_fields = st.fixed_dictionaries(
    {
        "action": st.fixed_dictionaries(
            {
                "lateral": st.sampled_from([x.value for x in LATERALS]),
                "longitudinal": st.sampled_from([x.value for x in LONGITUDINALS]),
            }
        ),
        "entities": st.lists(_entity, max_size=6, unique_by=lambda e: e["id"]),
        "environment": st.fixed_dictionaries(
            {
                "traffic_light": st.sampled_from(["red", "yellow", "green", "red_left_arrow", "none"]),
                "signs": st.lists(
                    st.sampled_from(["stop", "yield", "no_left_turn", "no_right_turn", "slow"]),
                    max_size=2,
                    unique=True,
                ),
            }
        ),
        "ego": st.fixed_dictionaries({"speed": st.floats(0, 30)}),
    }
)

DEFAULT_LOGIC = SafetyLogic.from_settings(LogicSettings())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(_step_fields, min_size=1, max_size=6))
def test_final_action_never_breaks_an_active_hard_constraint(steps: list[dict[str, object]]) -> None:
    guard = _Session(DEFAULT_LOGIC)
    decls = {c.name: c for c in DEFAULT_LOGIC.rules.constraints}
    for seq, fields in enumerate(steps, start=1):
        decision = guard.check(_step(seq, **fields))
        final = Action(lateral=decision.action.lateral, longitudinal=decision.action.longitudinal)
        for entry in decision.state:
            if entry.active and decls[entry.constraint].hard:
                assert action_space.allows(decls[entry.constraint].allowed_mask, final), (entry, final)
        base = decision.base_action
        assert base is not None
        base_action = Action(lateral=base.lateral, longitudinal=base.longitudinal)
        safe = all(
            action_space.allows(decls[e.constraint].allowed_mask, base_action)
            for e in decision.state
            if e.active
        )
        # Minimal intervention: a safe action is never changed, and an unsafe one always is.
        assert decision.violation is not safe
        if safe:
            assert decision.action == base and not decision.revised
        else:
            assert decision.revised and decision.violated
