"""Path-aware grounding: regions and lateral cues relative to the ego's path (``ego.path``), the path cues
(In_Path, Near_Path, Conflict, Soon) and the Ego_In_Junction predicate."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from services.core.domain import EgoState, Entity, Environment, Region
from services.logic import vocabulary as vocab
from services.logic.features import (
    CueThresholds,
    environment_bits,
    observe,
    path_coordinates,
)
from services.logic.settings import LogicSettings

T = CueThresholds.from_settings(LogicSettings(lane_half_width_m=1.8))


def _left_turn(radius: float = 12.0, approach: float = 10.0) -> tuple[tuple[float, float], ...]:
    """Straight for ``approach`` metres, then a quarter circle to the left (ego frame: x forward, y left)."""
    points = [(0.0, 0.0), (approach, 0.0)]
    for i in range(1, 10):
        a = math.radians(10 * i)
        points.append((approach + radius * math.sin(a), radius * (1.0 - math.cos(a))))
    points.append((approach + radius, radius + 20.0))  # then straight on, to the left of where the ego points
    return tuple(points)


def _observe(entity: dict[str, object], ego: EgoState) -> tuple[Region, set[str]]:
    o = observe(Entity.model_validate(entity), "e", ego, T)
    return vocab.REGIONS[o.region], {name for name, bit in vocab.CUE_BIT.items() if o.cues & bit}


def test_path_field_is_optional_and_validated() -> None:
    assert EgoState().path is None and EgoState().in_junction is None
    assert EgoState.model_validate({"speed": 3, "path": [[0, 0], [10, 0]], "in_junction": True}).in_junction
    with pytest.raises(ValidationError):
        EgoState.model_validate({"path": [[0, 0]]})  # a path needs two points
    with pytest.raises(ValidationError):
        EgoState.model_validate({"path": [[0, 0], [float("nan"), 1]]})


def test_path_coordinates_follow_the_turn() -> None:
    ego = EgoState(speed=5.0, path=_left_turn())
    # On the straight part the path frame is the ego frame.
    assert path_coordinates(ego, 5.0, 1.0) == pytest.approx((5.0, 1.0), abs=1e-6)
    # Half way round the turn: on the path, about a quarter circle plus the approach along it.
    mid = (10.0 + 12.0 * math.sin(math.radians(45)), 12.0 * (1 - math.cos(math.radians(45))))
    s, d = path_coordinates(ego, *mid)
    assert d == pytest.approx(0.0, abs=0.3) and s == pytest.approx(10.0 + 12.0 * math.pi / 4, abs=0.5)
    # No path: straight ahead.
    assert path_coordinates(EgoState(), 7.0, -2.0) == (7.0, -2.0)


def test_regions_follow_the_path() -> None:
    """A pedestrian standing on the far kerb straight ahead is 'front center' for a straight road, but off to
    the right of a left turn; one on the turn's exit is on the path although it is far to the left."""
    straight, turning = EgoState(speed=5.0), EgoState(speed=5.0, path=_left_turn())
    kerb = {"class": "pedestrian", "position": [30.0, 0.5], "velocity": [-5.0, 0.0]}
    assert _observe(kerb, straight)[0] is Region.FRONT_CENTER
    region, cues = _observe(kerb, turning)
    assert region is Region.FRONT_RIGHT and "in_path" not in cues and "near_path" not in cues
    exit_arm = {"class": "pedestrian", "position": [22.0, 18.0], "velocity": [-5.0, 0.0]}
    assert _observe(exit_arm, straight)[0] is Region.FRONT_LEFT
    region, cues = _observe(exit_arm, turning)
    assert region is Region.FRONT_CENTER and {"in_path", "near_path"} <= cues


def test_lateral_cues_use_the_ground_motion_across_the_path() -> None:
    """Turning, the ego sees a parked car move sideways relative to itself: it is not cutting in. A car that
    really drives across the turn's exit is crossing."""
    turning = EgoState(speed=5.0, path=_left_turn())
    parked = {"class": "car", "position": [24.0, 12.0], "velocity": [-5.0, 0.0]}  # relative = -ego speed
    cues = _observe(parked, turning)[1]
    assert "static" in cues and not {"cutting_in", "crossing"} & cues
    crossing = {"class": "car", "position": [20.0, 14.0], "velocity": [3.0, 0.0]}  # ground 8 m/s along x
    assert "crossing" in _observe(crossing, turning)[1]


def test_in_path_and_near_path() -> None:
    ego = EgoState(speed=8.0)
    assert {"in_path", "near_path"} <= _observe({"class": "car", "position": [20.0, 1.0]}, ego)[1]
    kerb = _observe({"class": "pedestrian", "position": [20.0, -3.2]}, ego)[1]
    assert "near_path" in kerb and "in_path" not in kerb
    assert not {"in_path", "near_path"} & _observe({"class": "car", "position": [20.0, 5.0]}, ego)[1]
    assert not {"in_path", "near_path"} & _observe({"class": "car", "position": [-8.0, 0.0]}, ego)[1]


def test_conflict_is_a_meeting_in_the_corridor() -> None:
    ego = EgoState(speed=8.0)
    # Walks into the lane 12 m ahead as the ego gets there (in at 1.4 s, ego there at 1.5 s).
    meets = {"class": "pedestrian", "position": [12.0, 4.0], "velocity": [-8.0, -1.5]}
    assert "conflict" in _observe(meets, ego)[1]
    # The same walk 60 m ahead: it has crossed long before the ego arrives.
    clears = {"class": "pedestrian", "position": [60.0, 4.0], "velocity": [-8.0, -1.5]}
    assert "conflict" not in _observe(clears, ego)[1]
    # Standing at the kerb, never entering the lane.
    kerb = {"class": "pedestrian", "position": [12.0, -3.0], "velocity": [-8.0, 0.0]}
    assert "conflict" not in _observe(kerb, ego)[1]
    # Standing in the lane ahead: the ego meets it (within its braking time).
    standing = {"class": "pedestrian", "position": [25.0, 0.0], "velocity": [-8.0, 0.0]}
    assert "conflict" in _observe(standing, ego)[1]
    # A car behind in the lane is never a conflict ahead, however fast it closes.
    assert (
        "conflict" not in _observe({"class": "car", "position": [-10.0, 0.0], "velocity": [6.0, 0.0]}, ego)[1]
    )


def test_a_slow_ego_may_creep_up_to_a_crossing() -> None:
    """Crossing traffic 25 m ahead: a stopped ego need not brake yet (it would meet it only after its braking
    time); an ego at 12 m/s must."""
    car = {"class": "car", "position": [25.0, 12.0], "velocity": [0.0, -6.0]}  # reaches the lane in ~1.7 s
    assert "conflict" not in _observe(car, EgoState(speed=0.0))[1]
    fast = {"class": "car", "position": [25.0, 12.0], "velocity": [-12.0, -6.0]}  # same car, ego at 12 m/s
    assert "conflict" in _observe(fast, EgoState(speed=12.0))[1]


def test_conflict_on_a_curved_path_matches_the_straight_solution() -> None:
    """The sampled conflict test (given path) agrees with the exact one (no path) on a straight path."""
    straight_path = EgoState(speed=8.0, path=((0.0, 0.0), (25.0, 0.0), (60.0, 0.0)))
    cases = [
        {"class": "pedestrian", "position": [12.0, 4.0], "velocity": [-8.0, -1.5]},
        {"class": "pedestrian", "position": [60.0, 4.0], "velocity": [-8.0, -1.5]},
        {"class": "car", "position": [30.0, 12.0], "velocity": [-8.0, -6.0]},
        {"class": "car", "position": [10.0, 3.5], "velocity": [-1.0, -1.0]},
    ]
    for case in cases:
        exact, sampled = _observe(case, EgoState(speed=8.0))[1], _observe(case, straight_path)[1]
        assert ("conflict" in exact) == ("conflict" in sampled), case


def test_soon_is_twice_the_ttc_threshold() -> None:
    ego = EgoState(speed=6.0)
    assert (
        "soon" in _observe({"class": "pedestrian", "position": [30.0, -3.2], "velocity": [-6.0, 0]}, ego)[1]
    )
    assert (
        "soon"
        not in _observe({"class": "pedestrian", "position": [40.0, -3.2], "velocity": [-6.0, 0]}, ego)[1]
    )


def test_ego_in_junction() -> None:
    bit = vocab.ENV_BIT["ego_in_junction"]
    assert environment_bits(Environment(), EgoState(speed=3.0, in_junction=True), T) & bit
    assert not environment_bits(Environment(), EgoState(speed=3.0, in_junction=False), T) & bit
    assert not environment_bits(Environment(), EgoState(speed=3.0), T) & bit
    assert vocab.known_predicate("Ego_In_Junction") and vocab.known_predicate("Front_Vru_Conflict")
    assert vocab.known_predicate("Vehicle_In_Path") and vocab.known_predicate("Front_Vru_Near_Path")


def test_stored_cue_bits_keep_their_positions() -> None:
    """New cues and predicates were appended: windows stored by an older version keep their meaning."""
    assert vocab.CUES[:11] == (
        "exists",
        "approaching",
        "away",
        "crossing",
        "crossing_left_to_right",
        "crossing_right_to_left",
        "cutting_in",
        "static",
        "closing_fast",
        "near",
        "adjacent",
    )
    assert vocab.ENV_PREDICATES.index("ego_in_junction") == len(vocab.ENV_PREDICATES) - 1


def test_a_fast_crossing_between_prediction_samples_is_a_conflict() -> None:
    # Crossing the corridor at 16 m/s it is inside (|d| <= 1.8) for 0.23 s, between two 0.25 s samples (d = -2.0
    # at 1.5 s, +2.0 at 1.75 s), 16 m ahead where the ego at 8 m/s then is. The exact straight-line solution sees
    # the meeting; a straight polyline path must too.
    car = {"class": "car", "position": [16.0, -26.0], "velocity": [-8.0, 16.0]}
    assert "conflict" in _observe(car, EgoState(speed=8.0))[1]
    assert "conflict" in _observe(car, EgoState(speed=8.0, path=((0.0, 0.0), (60.0, 0.0))))[1]


def test_traffic_on_a_ring_is_predicted_along_the_road_as_well() -> None:
    # The highway-env roundabout's first step (seed 1): the ego at 8 m/s at the entry with its route round the
    # ring; a ring car 33 m ahead-left, heading down and across at 17.7 m/s. On a straight line it passes behind
    # the ego's entry; on the ring it turns with the road and meets the ego there (it did, one step later).
    # Its motion relative to the path (kept along the road) predicts the meeting.
    path = (
        (0.0, 0.0), (2.0, 0.0), (2.5, 0.0), (4.5, -0.05), (6.5, -0.22), (8.5, -0.48), (10.5, -0.85), (12.5, -1.3),
        (14.5, -1.84), (16.5, -2.45), (18.5, -3.11), (19.5, -3.45), (27.63, -7.92), (28.71, -9.6), (29.95, -11.17),
        (31.34, -12.61), (32.87, -13.9), (34.51, -15.03), (36.27, -15.99), (36.87, -16.27), (38.73, -16.99),
    )  # fmt: skip
    ring_car = {"class": "car", "position": [30.361, 21.018], "velocity": [-21.981, -10.762]}
    assert "conflict" not in _observe(ring_car, EgoState(speed=8.0))[1]  # no path: the straight line only
    assert "conflict" in _observe(ring_car, EgoState(speed=8.0, path=path))[1]
