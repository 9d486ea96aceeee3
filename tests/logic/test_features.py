"""Grounding of predicates: regions from positions, motion cues from velocities, environment bits."""

from __future__ import annotations

import pytest

from services.core.domain import EgoState, Entity, Environment, Region
from services.logic import vocabulary as vocab
from services.logic.features import CueThresholds, environment_bits, observe, region_of
from services.logic.settings import LogicSettings

T = CueThresholds.from_settings(LogicSettings())


def _cues(entity: dict[str, object], speed: float | None = 10.0) -> set[str]:
    o = observe(Entity.model_validate(entity), "e", EgoState(speed=speed), T)
    return {name for name, bit in vocab.CUE_BIT.items() if o.cues & bit}


@pytest.mark.parametrize(
    ("x", "y", "region"),
    [
        (20.0, 0.0, Region.FRONT_CENTER),
        (20.0, 3.5, Region.FRONT_LEFT),
        (20.0, -3.5, Region.FRONT_RIGHT),
        (0.0, 3.5, Region.LEFT),
        (-8.0, -3.5, Region.RIGHT),
        (-20.0, 3.5, Region.REAR),
        (-4.0, 0.0, Region.REAR),
        (20.0, 1.75, Region.FRONT_CENTER),
    ],
)
def test_region_from_position(x: float, y: float, region: Region) -> None:
    assert region_of(x, y, T) is region


def test_region_given_wins_over_position() -> None:
    o = observe(
        Entity.model_validate({"class": "car", "position": [20, 0], "region": "left"}), "e", EgoState(), T
    )
    assert vocab.REGIONS[o.region] is Region.LEFT


def test_parked_car_ahead_is_approaching_static_and_closing_fast() -> None:
    cues = _cues({"class": "car", "position": [20.0, 0.0], "velocity": [-10.0, 0.0]})
    assert {"exists", "approaching", "static", "closing_fast", "adjacent"} <= cues
    assert "away" not in cues and "crossing" not in cues


def test_lead_car_pulling_away() -> None:
    cues = _cues({"class": "car", "position": [30.0, 0.0], "velocity": [2.0, 0.0]})
    assert "away" in cues and "approaching" not in cues and "static" not in cues


def test_ttc_threshold() -> None:
    slow = _cues({"class": "car", "position": [40.0, 0.0], "velocity": [-5.0, 0.0]})  # TTC 8 s
    assert "approaching" in slow and "closing_fast" not in slow


def test_crossing_directions() -> None:
    l2r = _cues({"class": "pedestrian", "position": [12.0, 4.0], "velocity": [-10.0, -1.2]})
    assert {"crossing", "crossing_left_to_right"} <= l2r and "crossing_right_to_left" not in l2r
    r2l = _cues({"class": "pedestrian", "position": [12.0, -4.0], "velocity": [-10.0, 1.2]})
    assert {"crossing", "crossing_right_to_left"} <= r2l
    # Walking away from the path on the left is not crossing.
    leaving = _cues({"class": "pedestrian", "position": [12.0, 4.0], "velocity": [-10.0, 1.2]})
    assert "crossing" not in leaving


def test_cut_in() -> None:
    cues = _cues({"class": "car", "position": [8.0, 3.0], "velocity": [-1.0, -1.0]})
    assert {"cutting_in", "near", "approaching", "adjacent"} <= cues
    keeps_lane = _cues({"class": "car", "position": [8.0, 3.5], "velocity": [-1.0, 0.0]})
    assert "cutting_in" not in keeps_lane


def test_static_needs_ego_speed() -> None:
    assert "static" not in _cues(
        {"class": "car", "position": [20.0, 0.0], "velocity": [-10.0, 0.0]}, speed=None
    )


def test_far_lane_is_not_adjacent() -> None:
    assert "adjacent" not in _cues({"class": "car", "position": [0.0, 7.0]})


def test_box_only_entity_exists_in_its_region() -> None:
    o = observe(
        Entity.model_validate({"class": "pedestrian", "box": [1, 2, 3, 4], "region": "front_right"}),
        "p",
        EgoState(),
        T,
    )
    # It exists, and nothing is known of its motion.
    assert o.cues == vocab.CUE_BIT["exists"] | vocab.CUE_BIT["unknown_motion"]
    assert vocab.REGIONS[o.region] is Region.FRONT_RIGHT


def test_environment_bits() -> None:
    env = Environment.model_validate({"traffic_light": "red", "signs": ["stop", "no_left_turn"]})
    bits = environment_bits(env, EgoState(speed=0.1), T)
    on = {name for name, bit in vocab.ENV_BIT.items() if bits & bit}
    assert on == {"solid_red_light", "red_light", "stop_sign", "no_left_turn_sign", "ego_stopped"}
    bits = environment_bits(Environment(), EgoState(speed=20.0), T)
    on = {name for name, bit in vocab.ENV_BIT.items() if bits & bit}
    assert on == {"no_traffic_light", "ego_moving", "ego_fast"}


def test_target_predicate_names() -> None:
    p = vocab.target_predicate("Front_Left_Region_Vehicle_Exists")
    q = vocab.target_predicate("Front_Center_Bicycle_Approaching")
    assert p is not None and q is not None
    fl, fc = vocab.REGIONS.index(Region.FRONT_LEFT), vocab.REGIONS.index(Region.FRONT_CENTER)
    car, cyclist = vocab.CLASSES.index("car"), vocab.CLASSES.index("cyclist")  # type: ignore[arg-type]
    assert p.holds(fl, car, vocab.CUE_BIT["exists"]) and not p.holds(fc, car, vocab.CUE_BIT["exists"])
    assert q.holds(fc, cyclist, vocab.CUE_BIT["approaching"]) and not q.holds(
        fc, car, vocab.CUE_BIT["approaching"]
    )
    assert vocab.target_predicate("Front_Center_Unicorn_Exists") is None


def test_conflict_reach_is_where_the_bodies_touch_or_the_lane_whichever_is_wider() -> None:
    # Defaults: a 3.5 m lane (half 1.75), a 2 m wide ego, bodies at their centres.
    reach = dict(zip(vocab.CLASSES, T.conflict_half_width, strict=True))
    assert reach["car"] == pytest.approx(2.0)  # 1.0 + 1.0: wider than the lane's half
    assert reach["truck"] == pytest.approx(2.3)
    assert reach["pedestrian"] == pytest.approx(1.75)  # 1.0 + 0.3 is inside the lane: the lane counts
    wide = CueThresholds.from_settings(LogicSettings(lane_half_width_m=2.5))
    assert set(wide.conflict_half_width) == {2.5}
    edges = CueThresholds.from_settings(LogicSettings(rss_position_reference="nearest_point"))
    assert set(edges.conflict_half_width) == {1.75}  # positions mark edges: only the ego's half width


def test_a_car_crossing_close_enough_to_touch_the_ego_is_a_conflict() -> None:
    # A car 10 m to the left, 2.1 m ahead, crossing at 10 m/s in front of an ego at 10 m/s (relative velocity
    # (-10, -10)): its centre is within 2.0 m of the ego's line from 0.8 s, within 1.75 m only from 0.825 s,
    # and at 0.81 s it is 6 m behind the ego's centre (past it). So it reaches the ego's side only within the
    # bodies' reach, not the lane's half width: a conflict for a car, and none for a pedestrian on the same
    # course (its body does not reach the ego before it is past).
    car = {"class": "car", "position": [2.1, 10.0], "velocity": [-10.0, -10.0]}
    assert "conflict" in _cues(car)
    assert "conflict" not in _cues(car | {"class": "pedestrian"})
