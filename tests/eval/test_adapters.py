"""The world -> ego frame conversion (highway-env's y points right), scenes, steps and action mappings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.core.domain import Lateral, Longitudinal
from services.eval.adapters import (
    META_ACTIONS,
    base_action,
    meta_action,
    scene_from_observation,
    structured,
    to_ego_frame,
    to_step,
)


def test_heading_along_x_flips_y() -> None:
    # Heading +x: a vehicle at world y = +4 (one lane "down" on screen) is on the ego's RIGHT.
    assert to_ego_frame(10.0, 4.0, 0.0) == pytest.approx((10.0, -4.0))
    assert to_ego_frame(-5.0, -4.0, 0.0) == pytest.approx((-5.0, 4.0))


def test_rotation_by_heading() -> None:
    # Heading +y (pi/2, driving "down" the screen): world +y is forward, world +x is on the ego's left.
    assert to_ego_frame(0.0, 3.0, math.pi / 2) == pytest.approx((3.0, 0.0), abs=1e-9)
    assert to_ego_frame(2.0, 0.0, math.pi / 2) == pytest.approx((0.0, 2.0), abs=1e-9)
    # Heading -y (-pi/2, the intersection's ego drives up the screen): world +x is on the right.
    assert to_ego_frame(2.0, 0.0, -math.pi / 2) == pytest.approx((0.0, -2.0), abs=1e-9)
    assert to_ego_frame(0.0, -7.0, -math.pi / 2) == pytest.approx((7.0, 0.0), abs=1e-9)


def test_scene_from_kinematics_rows() -> None:
    obs = np.array(
        [
            [1, 100.0, 4.0, 25.0, 0.0, 0.0],  # ego, lane 1
            [1, 120.0, 4.0, 20.0, 0.0, 0.0],  # lead, same lane, 5 m/s slower
            [1, 95.0, 0.0, 30.0, 0.0, 0.0],  # lane 0 (smaller y = left), behind, faster
            [1, 130.0, 8.0, 25.0, 0.0, 0.0],  # lane 2 (right)
            [0, 0.0, 0.0, 0.0, 0.0, 0.0],  # padding
        ]
    )
    scene = scene_from_observation(obs, lane=1, lanes=3)
    assert scene.ego_speed == pytest.approx(25.0)
    assert len(scene.others) == 3
    lead = scene.lead(0)
    assert lead is not None and (lead.x, lead.y, lead.vx, lead.vy) == pytest.approx((20.0, 0.0, -5.0, 0.0))
    (left,) = scene.in_lane(1)
    assert (left.x, left.y, left.vx) == pytest.approx((-5.0, 4.0, 5.0))
    (right,) = scene.in_lane(-1)
    assert (right.x, right.y) == pytest.approx((30.0, -4.0))


def test_step_carries_cars_in_the_ego_frame() -> None:
    obs = np.array([[1, 0.0, 0.0, 10.0, 0.0, 0.0], [1, 8.0, -4.0, 12.0, 0.0, 0.0]])
    step = to_step(
        scene_from_observation(obs),
        session_id="s",
        seq=1,
        timestamp=0.0,
        action=structured(base_action("IDLE")),
    )
    (car,) = step.entities
    assert car.cls == "car" and car.position == (8.0, 4.0) and car.velocity == (2.0, 0.0)
    assert step.ego.speed == 10.0


def test_action_mappings_round_trip() -> None:
    for meta in META_ACTIONS:
        a = base_action(meta)
        assert meta_action(a.lateral, a.longitudinal) == meta
    # Braking wins over a lane change; stop is SLOWER (0 m/s is among the target speeds).
    assert meta_action(Lateral.CHANGE_LANE_LEFT, Longitudinal.DECELERATE) == "SLOWER"
    assert meta_action(Lateral.STRAIGHT, Longitudinal.STOP) == "SLOWER"
    assert meta_action(Lateral.CHANGE_LANE_RIGHT, Longitudinal.KEEP, lane_changes=False) == "IDLE"


def test_intersection_steps_carry_the_planned_route_and_junction_flag() -> None:
    """intersection-v0: the ego's route ahead (its lane, then the lanes of its planned route) goes to the guard
    as ego.path, starting at the ego; the multi-lane highway sends none (straight ahead is its route)."""
    from services.eval.adapters import HighwayEnv

    env = HighwayEnv("intersection-v0")
    try:
        scene = env.reset(3)
        assert scene.path is not None and scene.path[0] == (0.0, 0.0) and len(scene.path) > 5
        length = sum(math.dist(a, b) for a, b in zip(scene.path, scene.path[1:], strict=False))
        assert 30.0 <= length <= 42.0
        assert scene.in_junction is False
        step = to_step(scene, session_id="s", seq=1, timestamp=0.0, action=structured(base_action("IDLE")))
        assert step.ego.path == scene.path and step.ego.in_junction is False
        seen_inside = False
        for _ in range(8):
            scene, crashed, done, _ = env.step("FASTER")
            seen_inside = seen_inside or bool(scene.in_junction)
            if crashed or done:
                break
        assert seen_inside  # it drove through the junction at some point
    finally:
        env.close()
    highway = HighwayEnv("highway-fast-v0")
    try:
        assert highway.reset(0).path is None
    finally:
        highway.close()


def test_roundabout_steps_carry_the_route_around_the_ring() -> None:
    """roundabout-v0 (a curved two-lane road): the planned route, whose ring lanes highway-env leaves open
    ("any lane"), goes to the guard as a curving ego.path, and being on the ring counts as in the junction."""
    from services.eval.adapters import HighwayEnv

    env = HighwayEnv("roundabout-v0")
    try:
        scene = env.reset(1)
        assert scene.path is not None and scene.path[0] == (0.0, 0.0) and len(scene.path) > 5
        assert max(abs(y) for _, y in scene.path) > 3.0  # it bends with the ring, unlike a straight lane
        assert scene.in_junction is False  # still on the entry lane
        on_ring = False
        for _ in range(10):
            scene, crashed, done, _ = env.step("IDLE")
            on_ring = on_ring or bool(scene.in_junction)
            if crashed or done:
                break
        assert on_ring
    finally:
        env.close()


def test_the_ego_yaw_rate_is_its_heading_change_left_positive() -> None:
    """The scene's yaw rate is the heading change over the last step (None before the first), in the guard's
    convention (left > 0; highway-env's headings grow to the right); a step sends it only when asked."""
    from services.eval.adapters import HighwayEnv

    env = HighwayEnv("roundabout-v0")
    try:
        scene = env.reset(1)
        assert scene.yaw_rate is None
        rates = []
        for _ in range(8):
            heading = float(env.unwrapped.vehicle.heading)
            scene, crashed, done, _ = env.step("IDLE")
            turned = math.remainder(float(env.unwrapped.vehicle.heading) - heading, 2.0 * math.pi)
            assert scene.yaw_rate == pytest.approx(-turned * env.policy_frequency)
            rates.append(scene.yaw_rate)
            if crashed or done:
                break
        assert max(abs(r) for r in rates) > 0.1  # the route through the ring turns
        action = structured(base_action("IDLE"))
        assert to_step(scene, session_id="s", seq=1, timestamp=0.0, action=action).ego.yaw_rate is None
        sent = to_step(scene, session_id="s", seq=1, timestamp=0.0, action=action, yaw_rate=True)
        assert sent.ego.yaw_rate == pytest.approx(scene.yaw_rate, abs=1e-4)
    finally:
        env.close()
