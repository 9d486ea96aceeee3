"""RSS distances against values worked by hand from the paper's equations, and the action-over-horizon check."""

from __future__ import annotations

import math

import pytest

from services.logic import rss

P = rss.RssParameters(
    response_time_s=0.5,
    accel_max=2.0,
    brake_min=4.0,
    brake_max=6.0,
    brake_min_correct=3.0,
    lat_accel_max=0.2,
    lat_brake_min=0.8,
    lat_margin_m=0.3,
    min_gap_m=1.0,
    accelerate=2.0,
    keep=0.0,
    decelerate=-3.0,
    stop=-6.0,
    lane_change_mps=1.5,
    accelerate_hold_s=2.0,
)
CAR = rss.Body(2.5, 1.0)


def test_same_direction_by_hand() -> None:
    # v_r = 25, v_f = 21.5: 25*0.5 + 0.5*2*0.25 + (25 + 1)^2 / 8 - 21.5^2 / 12 = 12.5 + 0.25 + 84.5 - 38.5208
    assert rss.longitudinal_same_direction(25.0, 21.5, P) == pytest.approx(58.7292, abs=1e-3)
    # A fast front car needs no distance at all: the bracket is clipped at 0.
    assert rss.longitudinal_same_direction(5.0, 30.0, P) == 0.0
    # Standstill: only the response-time creep, 0.5*2*0.25 + 1^2/8.
    assert rss.longitudinal_same_direction(0.0, 0.0, P) == pytest.approx(0.375)


def test_opposite_directions_by_hand() -> None:
    # v1 = 10 (correct lane), |v2| = 15: (10+11)/2*0.5 + 11^2/6 + (15+16)/2*0.5 + 16^2/8
    assert rss.longitudinal_opposite(10.0, -15.0, P) == pytest.approx(5.25 + 121 / 6 + 7.75 + 32.0, abs=1e-9)


def test_lateral_by_hand() -> None:
    # c1 moving towards c2 at 1 m/s, c2 still: mu + (1 + 1.1)/2*0.5 + 1.1^2/1.6 - ((0 - 0.1)/2*0.5 - 0.1^2/1.6)
    expected = 0.3 + 0.525 + 0.75625 - (-0.025 - 0.00625)
    assert rss.lateral(1.0, 0.0, P) == pytest.approx(expected)
    # Both still: mu + rho^2 a + (rho a)^2 / b = 0.3 + 0.05 + 0.0125.
    assert rss.lateral(0.0, 0.0, P) == pytest.approx(0.3625)


def test_headway() -> None:
    assert rss.time_headway(15.8, 25.0) == pytest.approx(0.632)
    assert math.isinf(rss.time_headway(3.0, 0.0))


def _check(gap: float, v_ego: float, v_lead: float, horizon: float = 1.0) -> rss.LongitudinalVerdict | None:
    kin = rss.ego_kinematics(v_ego, horizon, P)
    return rss.longitudinal_check(kin, rss.Relative(gap + 5.0, 0.0, v_lead, 0.0), CAR, CAR, P)


def _lead(gap: float, v_ego: float, v_lead: float, horizon: float = 1.0) -> rss.LongitudinalVerdict:
    verdict = _check(gap, v_ego, v_lead, horizon)
    assert verdict is not None
    return verdict


def _unsafe(gap: float, v_ego: float, v_lead: float, horizon: float = 1.0) -> tuple[bool, bool, bool, bool]:
    """Per action; no verdict means clearly safe for every action."""
    verdict = _check(gap, v_ego, v_lead, horizon)
    return verdict.unsafe if verdict is not None else (False, False, False, False)


def test_the_reported_miss_is_unsafe_to_speed_up_or_keep() -> None:
    # Issue #13: 25 m/s, a car 15.8 m ahead closing at 3.5 m/s (time to collision 4.5 s).
    verdict = _lead(15.8, 25.0, 21.5)
    assert verdict.unsafe_now and verdict.minimum_now_m == pytest.approx(59.7292, abs=1e-3)
    accelerate, keep, decelerate, stop = verdict.unsafe
    assert accelerate and keep
    assert not stop  # full braking restores the distance over the horizon


def test_actions_are_graded_over_the_horizon() -> None:
    # Equal speeds at 50 m (minimum 46.2 m): keeping speed stays safe for a second, speeding up does not.
    accelerate, keep, decelerate, stop = _unsafe(47.0, 25.0, 25.0)
    assert accelerate and not keep and not decelerate and not stop
    # Far behind a slower car: everything is safe for one second.
    assert not any(_unsafe(150.0, 25.0, 20.0))
    assert _check(150.0, 25.0, 20.0) is None  # decided by the quick bound
    # Slightly short at equal speed: gentle braking recovers the distance, keeping speed does not.
    accelerate, keep, decelerate, stop = _unsafe(44.0, 25.0, 25.0)
    assert accelerate and keep and not decelerate and not stop
    # Closing fast on a standing car: decelerating is not enough where stopping is.
    accelerate, keep, decelerate, stop = _unsafe(33.0, 13.9, 0.0, horizon=0.1)
    assert keep and decelerate and not stop


def test_standstill_gap() -> None:
    # Standing behind a standing car: creeping forward breaks the standstill distance (0.375 + 1 m).
    accelerate, keep, _, _ = _unsafe(1.35, 0.0, 0.0, horizon=0.1)
    assert accelerate
    assert not any(_unsafe(3.0, 0.0, 0.0, horizon=0.1)[1:])


def test_entities_beside_or_behind_do_not_count_longitudinally() -> None:
    kin = rss.ego_kinematics(25.0, 1.0, P)
    beside = rss.longitudinal_check(kin, rss.Relative(20.0, 3.5, 20.0, 0.0), CAR, CAR, P)
    assert beside is None  # the next lane, going straight: laterally safe throughout
    behind = rss.longitudinal_check(kin, rss.Relative(-10.0, 0.0, 30.0, 0.0), CAR, CAR, P)
    assert behind is None
    # The same car drifting towards the ego's lane at 1.5 m/s does count: a cut-in.
    cut_in = rss.longitudinal_check(kin, rss.Relative(20.0, 3.5, 24.0, -1.5), CAR, CAR, P)
    assert cut_in is not None and cut_in.unsafe[0]


def test_lane_change_towards_a_faster_car_behind() -> None:
    # 15 m behind in the left lane at 30 m/s: Definition 1 with that car as the rear one, 84.3 m.
    kin = rss.ego_kinematics(25.0, 1.0, P)
    hit = rss.lane_change_unsafe(kin, rss.Relative(-15.0, 4.0, 30.0, 0.0), CAR, CAR, 1, 4.0, P)
    assert hit is not None
    assert hit[1] == pytest.approx(rss.longitudinal_same_direction(30.0, 25.0, P) + 1.0)
    # Changing to the right is not affected by it, and a slow car far behind does not block the change.
    assert rss.lane_change_unsafe(kin, rss.Relative(-15.0, 4.0, 30.0, 0.0), CAR, CAR, -1, 4.0, P) is None
    assert rss.lane_change_unsafe(kin, rss.Relative(-40.0, 4.0, 20.0, 0.0), CAR, CAR, 1, 4.0, P) is None


def test_clearing_means_out_of_the_way_by_the_end_of_the_horizon() -> None:
    kin = rss.ego_kinematics(8.0, 1.0, P)
    # Crossing in front and moving off sideways at 8 m/s: 9 m to the right after 1 s, beyond the 2.3 m margin.
    assert rss.clearing(kin, rss.Relative(5.0, -1.0, 0.0, -8.0), CAR, CAR)
    # Coming towards the corridor is not clearing, even while it is still outside the margin at the end.
    assert not rss.clearing(kin, rss.Relative(20.0, -6.0, 0.0, 3.0), CAR, CAR)
    fast = rss.ego_kinematics(25.0, 1.0, P)
    # A lead in the ego's lane stays in the way (a missed detection of it is still a car there).
    assert not rss.clearing(fast, rss.Relative(20.0, 0.0, 20.0, 0.0), CAR, CAR)
    # A slow car in the next lane is passed: behind the ego's rear even if the ego brakes at "stop" (22 m in 1 s).
    assert rss.clearing(fast, rss.Relative(3.0, 3.5, 10.0, 0.0), CAR, CAR)
    assert not rss.clearing(fast, rss.Relative(3.0, 3.5, 15.0, 0.0), CAR, CAR)  # ends 4 m back: overlapping
    # Behind in the next lane: falling back at 20 m/s it is out of the way; coming up at 29 m/s it is not,
    # though it still ends behind (-15 + 29 - 22 = -8 m): a missed detection of it is still a car closing in.
    assert rss.clearing(fast, rss.Relative(-15.0, 3.5, 20.0, 0.0), CAR, CAR)
    assert not rss.clearing(fast, rss.Relative(-15.0, 3.5, 29.0, 0.0), CAR, CAR)


def test_a_conflict_point_asks_no_room_to_hold_the_speed() -> None:
    # 6.6 m/s, a standing obstacle 40 m ahead: accelerating for 1 s ends 27.4 m from it (minimum 17.1 m), but the
    # 8.6 m/s reached cannot be held for accelerate_hold_s (2 s) more. A car crossing there is gone by then.
    kin = rss.ego_kinematics(6.6, 1.0, P)
    standing = rss.longitudinal_check(kin, rss.Relative(40.0, 0.0, 0.0, 0.0), CAR, CAR, P)
    crossing = rss.longitudinal_check(
        kin, rss.Relative(40.0, 0.0, 0.0, 0.0), CAR, CAR, P, lateral_always=True
    )
    assert standing is not None and standing.unsafe[0]
    assert crossing is not None and not any(crossing.unsafe)


def test_crossing_traffic_is_a_place_to_stop_short_of_not_an_oncoming_car() -> None:
    kin = rss.ego_kinematics(8.0, 1.0, P)
    # Crossing the corridor (5 m/s across, 1 m/s towards the ego along it): Definition 1 with a front car that
    # stops at once, 8*0.5 + 0.5*2*0.25 + 9^2/8 + 1 = 15.375 m (Definition 2 would ask 20.0 m).
    crossing = rss.longitudinal_check(kin, rss.Relative(20.0, 1.0, -1.0, -5.0), CAR, CAR, P)
    assert crossing is not None and crossing.minimum_now_m == pytest.approx(15.375)
    # Driving towards the ego along its lane: Definition 2, 17.75 + (10 + 11)/2*0.5 + 11^2/8 + 1 = 39.125 m.
    oncoming = rss.longitudinal_check(kin, rss.Relative(60.0, 0.0, -10.0, 0.0), CAR, CAR, P)
    assert oncoming is not None and oncoming.minimum_now_m == pytest.approx(39.125)
    # At 40 degrees to the path (under the default 45): still traffic along the lane, Definition 2.
    diagonal = rss.longitudinal_check(kin, rss.Relative(60.0, 0.0, -10.0, 8.4), CAR, CAR, P)
    assert diagonal is not None and diagonal.minimum_now_m == pytest.approx(39.125)


def test_crossing_traffic_on_its_way_out_of_the_corridor_is_out_of_the_way() -> None:
    kin = rss.ego_kinematics(8.0, 1.0, P)

    # In the corridor (half width 0.3625 + 1 + 1 = 2.3625 m) 1 m left of the line, crossing to the right at 8 m/s:
    # 3.3625 m to go, and braking at a_max,brake = 6 m/s^2 it would need 64/12 = 5.33 m to stop, so it leaves,
    # after (8 - sqrt(64 - 12*3.3625))/6 = 0.5228 s. The ego speeding up covers 8*0.5228 + 0.5228^2 = 4.456 m by
    # then and the entity comes 0.5228 m nearer: gaps from 6 - 0.5228 - 4.456 + 1 = 5.979 m leave the metre.
    def check(gap: float, vd: float) -> rss.LongitudinalVerdict | None:
        return rss.longitudinal_check(kin, rss.Relative(gap + 5.0, 1.0, -1.0, vd), CAR, CAR, P)

    assert check(15.0, -8.0) is None
    assert check(6.0, -8.0) is None
    assert check(5.9, -8.0) is not None
    # At 6 m/s across it could stop in the corridor (36/12 = 3 m < 3.3625 m): a place to stop short of.
    slow = check(15.0, -6.0)
    assert slow is not None and slow.minimum_now_m == pytest.approx(15.375)
    # Leaving by the near side is sooner: 2.3625 - 1 = 1.3625 m at 8 m/s to the left takes
    # (8 - sqrt(64 - 12*1.3625))/6 = 0.1829 s, the ego covering 1.496 m: 3 m of gap is enough, 2 m is not.
    assert check(3.0, 8.0) is None
    assert check(2.0, 8.0) is not None
    assert rss.leaves_corridor(kin, 1.0, -1.0, 1.0, 8.0, 2.3625, P) is False


def test_crossing_traffic_that_reaches_the_corridor_behind_the_ego_is_no_front_car() -> None:
    kin = rss.ego_kinematics(14.0, 1.0, P)

    def check(s: float) -> rss.LongitudinalVerdict:
        verdict = rss.longitudinal_check(kin, rss.Relative(s, 12.0, 0.0, -12.0), CAR, CAR, P, crossing=True)
        assert verdict is not None
        return verdict

    # 12 m to the left, crossing towards the ego's line at 12 m/s: in the corridor (|d| < 2.3625 m) from 0.803 s
    # on (the sample at 1.0 s). Its centre 2 m ahead of the ego's: by 0.803 s the ego has gone 11.24 m keeping on
    # and 9.31 m stopping (-6 m/s^2), gaps of -14.2 and -12.3 m, below -2 * 5 m: wholly past it, for every action.
    # It crosses behind the ego.
    assert not any(check(2.0).unsafe)
    # 6 m ahead: keeping on the ego is past it (-10.2 m); braking (-3 m/s^2: 10.28 m, a gap of -9.3 m) or stopping
    # (-8.3 m) it is still level with it and would be hit.
    assert check(6.0).unsafe == (False, False, True, True)
    # 12 m ahead it reaches the corridor beside the ego keeping on (-4.2 m: the bodies overlap), 40 m ahead in
    # front of it: keeping on is unsafe either way.
    assert check(12.0).unsafe[1]
    assert check(40.0).unsafe[1]


def test_an_ego_that_would_draw_past_an_entity_in_its_corridor_has_not_passed_it() -> None:
    """A car standing 8 m ahead in the corridor, a 10 s horizon (samples 2.5 s apart): keeping on at 10 m/s the
    ego is 22 m "past" it at the first sample, but it got there through the car."""
    kin = rss.ego_kinematics(10.0, 10.0, P)
    standing = rss.longitudinal_check(kin, rss.Relative(8.0, 0.0, 0.0, 0.0), CAR, CAR, P)
    assert standing is not None and standing.unsafe[1] and standing.unsafe[0]
    # Coming slowly into the corridor from the side (4 m left at 1 m/s: in from 1.64 s on, when the ego keeping on
    # is level with it, a gap of 19 - 16.4 - 5 = -2.4 m): the samples, at which the ego is 11 m and more past it,
    # are no proof of passing it clear.
    side = rss.longitudinal_check(kin, rss.Relative(19.0, 4.0, 0.0, -1.0), CAR, CAR, P, crossing=True)
    assert side is not None and side.unsafe[1]


def _escape(gap: float, v_lead: float, *, d: float = 0.0, vd: float = 0.0, side: int = 1) -> bool:
    kin = rss.ego_kinematics(30.0, 1.0, P)
    return rss.lane_change_escape(kin, rss.Relative(gap + 5.0, d, v_lead, vd), CAR, CAR, side, 4.0, P)


def test_a_lane_change_escapes_a_lead_it_clears_sideways_in_time() -> None:
    # Ego 30 m/s, lead 25 m/s in its lane. Clear sideways after (1 + 1 + 0.3) / 1.5 = 1.533 s; the lead braking
    # at 6 m/s^2 meanwhile covers 25*1.533 - 3*1.533^2 = 31.28 m, the ego 46.0 m: the gap ends at g - 14.72 m,
    # so a way out from g = 15.72 m (the standstill metre left).
    assert _escape(29.0, 25.0)
    assert _escape(16.0, 25.0)
    assert not _escape(15.5, 25.0)
    # Offset 0.5 m to the left, the lead takes (0.5 + 2.3) / 1.5 = 1.867 s to clear going left, 1.2 s going right.
    assert not _escape(17.0, 25.0, d=0.5, side=1)
    assert _escape(17.0, 25.0, d=0.5, side=-1)
    # Already moving apart at 3 m/s (the ego drifting left): clear after 0.767 s, the lead covering 17.40 m and
    # the ego 23.0 m, so 8 m is enough where it is not from a standing start.
    assert _escape(8.0, 25.0, vd=-3.0, side=1)
    assert not _escape(8.0, 25.0)
    # Oncoming or crossing traffic is no lane to leave.
    assert not _escape(60.0, -10.0)
    assert not _escape(29.0, 5.0, vd=-8.0)


def test_a_vehicle_known_not_to_follow_a_lane_beside_the_ego_is_judged_where_it_goes() -> None:
    """``crossing``: 30 m to the side, coming towards the ego's line at 12 m/s while moving back along it at
    14 m/s (40 degrees: lane-following by the angle). As lane-following traffic its RSS lateral distance
    (μ + the lateral terms at 0.8 m/s² of lateral braking: over 90 m) covers the ego; as crossing traffic only
    where it will be counts, and within the horizon it stays 18 m and more away."""
    p = P
    kin = rss.ego_kinematics(14.6, 1.0, p)
    rel = rss.Relative(12.0, 30.0, -14.0, -12.0)
    assert rss.lateral(12.0, 0.0, p) > 90.0
    verdict = rss.longitudinal_check(kin, rel, CAR, CAR, p)
    assert verdict is not None and verdict.unsafe[1]
    assert rss.longitudinal_check(kin, rel, CAR, CAR, p, crossing=True) is None
