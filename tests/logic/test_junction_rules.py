"""The shipped rules at junctions: yielding to crossing traffic and to pedestrians on the ego's path (not on
straight-lane regions), and the release of past hazards once the ego is committed inside the junction."""

from __future__ import annotations

import math

from services.core.domain import Step
from services.logic import vocabulary as vocab
from services.logic.engine import SafetyLogic, StepRecord
from services.logic.features import path_coordinates
from services.logic.settings import LogicSettings

LOGIC = SafetyLogic.from_settings(LogicSettings(lane_half_width_m=1.8))


def _left_turn(approach: float, radius: float = 10.0) -> list[list[float]]:
    points = [[0.0, 0.0], [approach, 0.0]]
    for i in range(1, 10):
        a = math.radians(10 * i)
        points.append([approach + radius * math.sin(a), radius * (1.0 - math.cos(a))])
    points.append([approach + radius, radius + 30.0])
    return points


def _step(seq: int, speed: float, entities: list[dict[str, object]], **ego: object) -> Step:
    return Step.model_validate(
        {
            "session_id": "j",
            "seq": seq,
            "timestamp": seq * 0.5,
            "action": {"lateral": "turn_left", "longitudinal": "accelerate"},
            "entities": entities,
            "environment": ego.pop("environment", {}),
            "ego": {"speed": speed, **ego},
        }
    )


def _cues(step: Step, i: int) -> set[str]:
    o = LOGIC.assess(step, []).record.entities[i]
    return {name for name, bit in vocab.CUE_BIT.items() if o.cues & bit}


def _violated(step: Step, history: list[StepRecord] | None = None) -> set[str]:
    a = LOGIC.assess(step, history or [])
    return {v.constraint for v in a.violated}


# An oncoming car heading for the left turn's crossing point (ego frame, x forward, y left).
ONCOMING = {"id": "car", "class": "car", "position": [28.0, 3.6], "velocity": [-10.0, 0.0]}


def test_waiting_inside_the_junction_to_turn_left_yields_to_oncoming_traffic() -> None:
    """Stopped at the waiting point, the oncoming lane crosses the turn 7 m ahead; the car gets there in 1.5 s."""
    car = {**ONCOMING, "position": [20.0, 3.6]}
    assert "yield_to_crossing" in _violated(_step(1, 0.0, [car], path=_left_turn(0.0, 6.0), in_junction=True))
    # Waiting further back (the crossing 13 m ahead), the ego need not hold still yet: it may creep up.
    assert "yield_to_crossing" not in _violated(_step(1, 0.0, [car], path=_left_turn(4.0), in_junction=True))


def test_committed_and_moving_inside_the_junction_it_is_not_made_to_stop() -> None:
    moving = {**ONCOMING, "velocity": [-16.0, 0.0]}  # ground 10 m/s, ego at 6 m/s
    inside = _step(1, 6.0, [moving], path=_left_turn(1.0), in_junction=True)
    assert "conflict" in _cues(inside, 0)
    braking = {"yield_to_crossing", "rss_brake", "rss_stop"}
    assert not braking & _violated(inside)
    # The same scene on the approach: the ego can still give way, so it must.
    approach = _step(1, 6.0, [moving], path=_left_turn(1.0), in_junction=False)
    assert braking & _violated(approach)


def test_pedestrian_on_the_far_kerb_of_a_left_turn_is_not_in_the_way() -> None:
    """Straight ahead, 9 m away, standing: in the straight lane's 'front center' (yield), but well to the right
    of a left turn's path (no yield)."""
    ped = {"id": "ped", "class": "pedestrian", "position": [9.0, -1.0], "velocity": [-4.0, 0.0]}
    assert "yield_to_vru" in _violated(_step(1, 4.0, [ped]))
    path = _left_turn(0.5)
    assert abs(path_coordinates(_step(1, 4.0, [], path=path).ego, 9.0, -1.0)[1]) > 3.6
    assert "yield_to_vru" not in _violated(_step(1, 4.0, [ped], path=path))


def test_pedestrian_crossing_the_turns_exit_is_yielded_to() -> None:
    path = _left_turn(2.0)
    # On the exit arm's crossing, walking across it (the arm runs along +y; it walks towards -x at 1.2 m/s, the
    # ego doing 5 m/s along x): far to the left in the ego frame, on the path.
    ped = {"id": "ped", "class": "pedestrian", "position": [13.5, 9.0], "velocity": [-6.2, 0.0]}
    # 14 m from where it crosses, at 5 m/s the ego can still stop for it after keeping on one more step: it may
    # not speed up, and gives way when keeping on would leave it unable to stop. At 8 m/s that is now.
    slow = _violated(_step(1, 5.0, [ped], path=path))
    assert "rss_no_accelerate" in slow and "yield_to_vru" not in slow
    fast = {**ped, "velocity": [-9.2, 0.0]}
    assert "yield_to_vru" in _violated(_step(1, 8.0, [fast], path=path))


def test_past_vehicle_hazards_release_once_committed_in_the_junction() -> None:
    """A car cut in at step 1 and is gone at step 2: on the approach the hazard persists one step (detections
    flicker), inside the junction and moving it does not."""
    cut_in = {"id": "car", "class": "car", "position": [8.0, 3.0], "velocity": [-1.0, -1.5]}
    first = LOGIC.assess(_step(1, 8.0, [cut_in]), [])
    assert "rss_brake" in {v.constraint for v in first.violated}
    history = [first.record]
    assert "rss_brake" in _violated(_step(2, 8.0, []), history)
    assert "rss_brake" not in _violated(_step(2, 8.0, [], in_junction=True), history)


def test_the_approach_light_no_longer_holds_inside_the_junction() -> None:
    red = LOGIC.assess(_step(1, 5.0, [], environment={"traffic_light": "red"}), [])
    assert "stop_for_red" in {v.constraint for v in red.violated}
    # The light drops out of view: before the stop line it still holds (occlusion); past it, it does not.
    assert "stop_for_red" in _violated(_step(2, 5.0, []), [red.record])
    assert "stop_for_red" not in _violated(_step(2, 5.0, [], in_junction=True), [red.record])


# A car on a roundabout's far side: 31 m left of the ego's route, coming back along it at 14 m/s and towards it
# at 12.5 m/s (44 degrees to the route: "lane-following" by the angle alone); the ego at 14.6 m/s.
FAR_SIDE = {"id": "far", "class": "car", "position": [13.0, 31.0], "velocity": [-28.6, -12.5]}
STRAIGHT_ROUTE = [[0.0, 0.0], [60.0, 0.0]]


def test_a_vehicle_farther_from_the_route_than_a_neighbouring_lane_is_judged_where_its_course_goes() -> None:
    """RSS's lateral distance is made for cars moving along neighbouring lanes: at 12.5 m/s towards the ego it
    asks for over 100 m, and without a route the straight line ahead is all the guard knows, so it brakes. With
    the route, the car is two lane widths and more away from it: crossing traffic, judged where its course takes
    it (behind the ego by the time it gets there), so nothing is in the way."""
    cues = {"unsafe_keep", "unsafe_decelerate"}
    assert cues <= _cues(_step(1, 14.6, [FAR_SIDE]), 0)
    assert not cues & _cues(_step(1, 14.6, [FAR_SIDE], path=STRAIGHT_ROUTE), 0)
    assert not _violated(_step(1, 14.6, [FAR_SIDE], path=STRAIGHT_ROUTE))
    # Its course is still watched: the same car farther ahead reaches the route where the ego will be then.
    ahead = {**FAR_SIDE, "position": [70.0, 31.0]}
    assert "conflict" in _cues(_step(1, 14.6, [ahead], path=STRAIGHT_ROUTE), 0)


def test_a_vehicle_in_the_lane_beside_the_route_keeps_rss_lateral_distance() -> None:
    """Within a neighbouring lane of the route nothing changes: a car 4 m to the left drifting towards the ego
    at 1 m/s is judged by the RSS distances, with a route as without one."""
    beside = {"id": "b", "class": "car", "position": [12.0, 4.0], "velocity": [-3.0, -1.0]}
    without = _cues(_step(1, 14.6, [beside]), 0)
    assert "unsafe_accelerate" in without
    assert _cues(_step(1, 14.6, [beside], path=STRAIGHT_ROUTE), 0) == without
