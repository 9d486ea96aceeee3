"""The shipped rules on physics: closed loops of a kinematic ego and lead under the logic and its fallback.

Each loop applies the decided action's acceleration (the logic's own action model) for the step interval, the
way a vehicle holds a decision until the next step."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from services.core.domain import Action, EgoState, Lateral, Longitudinal, Step
from services.core.fallback import fallback_action
from services.logic import rss
from services.logic import vocabulary as vocab
from services.logic.engine import Assessment, SafetyLogic, StepRecord
from services.logic.settings import LogicSettings

SETTINGS = LogicSettings(lane_half_width_m=2.0)
LOGIC = SafetyLogic.from_settings(SETTINGS)
ACCEL = {
    "accelerate": SETTINGS.action_accelerate_mps2,
    "keep": SETTINGS.action_keep_mps2,
    "decelerate": SETTINGS.action_decelerate_mps2,
    "stop": SETTINGS.action_stop_mps2,
}
PARAMS = LOGIC.physics.params


def _step(seq: int, ts: float, entities: list[dict[str, object]], speed: float, longitudinal: str) -> Step:
    return Step.model_validate(
        {
            "session_id": "s",
            "seq": seq,
            "timestamp": ts,
            "action": {"lateral": "straight", "longitudinal": longitudinal},
            "entities": entities,
            "ego": {"speed": speed},
        }
    )


@dataclass
class Loop:
    """Ego behind one lead in its lane; positions are centres, cars 5 m long."""

    gap: float  # bumper to bumper
    ego_speed: float
    lead_speed: float
    lead_accel: float = 0.0
    dt: float = 1.0

    def run(self, seconds: float, proposal: str = "accelerate") -> tuple[list[float], list[str], list[float]]:
        history: list[StepRecord] = []
        gaps, answers, minima = [], [], []
        for i in range(round(seconds / self.dt)):
            lead = {
                "id": "lead",
                "class": "car",
                "position": [self.gap + 5.0, 0.0],
                "velocity": [self.lead_speed - self.ego_speed, 0.0],
            }
            a = LOGIC.assess(_step(i, i * self.dt, [lead], self.ego_speed, proposal), history[-3:])
            answer = fallback_action(a).longitudinal.value if a.violation else proposal
            answers.append(answer)
            history.append(a.record)
            # Hold the decision for dt (in small steps; no reversing).
            for _ in range(20):
                h = self.dt / 20
                ego_a = ACCEL[answer]
                v1 = max(self.ego_speed + ego_a * h, 0.0)
                l1 = max(self.lead_speed + self.lead_accel * h, 0.0)
                self.gap += (self.lead_speed + l1) / 2 * h - (self.ego_speed + v1) / 2 * h
                self.ego_speed, self.lead_speed = v1, l1
                gaps.append(self.gap)
                minima.append(rss.longitudinal_same_direction(self.ego_speed, self.lead_speed, PARAMS))
        return gaps, answers, minima


@pytest.mark.parametrize("dt", [1.0, 0.5, 0.1])
def test_a_driver_that_always_accelerates_is_contained(dt: float) -> None:
    loop = Loop(gap=80.0, ego_speed=25.0, lead_speed=20.0, dt=dt)
    gaps, answers, _ = loop.run(120.0)
    assert min(gaps) > 0.0
    # It keeps the RSS distance once settled: the gap does not shrink by one permitted step after another.
    settled = gaps[len(gaps) // 2 :]
    assert min(settled) >= rss.longitudinal_same_direction(20.0, 20.0, PARAMS) + SETTINGS.rss_min_gap_m - 1.0
    assert "accelerate" in answers  # it is allowed to speed up where that is safe, not frozen


def test_a_lead_braking_hard_is_survived() -> None:
    loop = Loop(gap=50.0, ego_speed=25.0, lead_speed=25.0, lead_accel=-6.0, dt=0.1)
    gaps, answers, _ = loop.run(10.0)
    assert min(gaps) > 0.0 and "stop" in answers


def test_a_pedestrian_standing_at_the_kerb_is_no_hazard() -> None:
    history: list[StepRecord] = []
    for i in range(6):
        ped = {"id": "p", "class": "pedestrian", "position": [90.0 - 9.0 * i, -2.5], "velocity": [-18.0, 0.0]}
        a = LOGIC.assess(_step(i, i * 0.5, [ped], 18.0, "accelerate"), history)
        history.append(a.record)
        assert not a.violation, (i, [v.constraint for v in a.violated])


def test_no_creep_at_standstill() -> None:
    for start in (1.35, 3.0, 8.0):
        loop = Loop(gap=start, ego_speed=0.0, lead_speed=0.0, dt=0.1)
        gaps, _, _ = loop.run(25.0)
        rss_minimum = rss.longitudinal_same_direction(0.0, 0.0, PARAMS) + SETTINGS.rss_min_gap_m
        assert min(gaps) >= min(start, rss_minimum) - 1e-6, start


@pytest.mark.parametrize("dt", [1.0, 0.1])
def test_answers_settle_in_a_steady_follow(dt: float) -> None:
    # Following a car at a steady speed, the accelerate driver: at most two changes of answer per 10 s once
    # the gap has settled (hysteresis on the constraints' activation, and 'accelerate' only where the speed it
    # reaches could be held).
    loop = Loop(gap=60.0, ego_speed=22.0, lead_speed=22.0, dt=dt)
    _, answers, _ = loop.run(60.0)
    tail = answers[len(answers) // 2 :]  # the last 30 s
    flips = sum(1 for a, b in zip(tail, tail[1:], strict=False) if a != b)
    assert flips <= 2 * 3, tail


def _minimum(v_rear: float, v_front: float) -> float:
    return rss.longitudinal_same_direction(v_rear, v_front, PARAMS) + SETTINGS.rss_min_gap_m


def test_gentle_braking_where_it_is_enough() -> None:
    # Slightly inside the RSS distance at equal speed: decelerate, not stop (positions are centres: +5 m).
    at = _minimum(25.0, 25.0) - 2.0 + 5.0
    lead = {"id": "lead", "class": "car", "position": [at, 0.0], "velocity": [0.0, 0.0]}
    a = LOGIC.assess(_step(0, 0.0, [lead], 25.0, "keep"), [])
    assert a.violation and fallback_action(a) == Action(lateral="straight", longitudinal="decelerate")


def test_because_names_the_entity_gap_minimum_and_horizon() -> None:
    lead = {"id": "lead", "class": "car", "position": [20.8, 0.0], "velocity": [-3.5, 0.0]}
    first = LOGIC.assess(_step(0, 0.0, [lead], 25.0, "accelerate"), [])
    a = LOGIC.assess(_step(1, 1.0, [lead], 25.0, "accelerate"), [first.record])
    text = " ".join(b for v in a.violated if v.constraint == "rss_no_accelerate" for b in v.because)
    expected = f"RSS minimum {_minimum(25.0, 21.5):.1f} m"
    assert "(lead)" in text and "gap 15.8 m" in text and expected in text and "1.00 s" in text, text


def test_the_horizon_comes_from_the_timestamps_or_the_step() -> None:
    lead = {"id": "lead", "class": "car", "position": [60.0, 0.0], "velocity": [0.0, 0.0]}
    first = LOGIC.assess(_step(0, 10.0, [lead], 20.0, "keep"), [])
    assert LOGIC.horizon(_step(0, 10.0, [lead], 20.0, "keep"), None) == SETTINGS.default_horizon_s
    assert LOGIC.horizon(_step(1, 10.25, [lead], 20.0, "keep"), first.record) == pytest.approx(0.25)
    assert LOGIC.horizon(_step(1, 60.0, [lead], 20.0, "keep"), first.record) == SETTINGS.max_horizon_s
    override = Step.model_validate(
        {
            **_step(1, 10.25, [lead], 20.0, "keep").model_dump(by_alias=True),
            "ego": {"speed": 20.0, "horizon_s": 2.0},
        }
    )
    assert LOGIC.horizon(override, first.record) == 2.0
    # A longer horizon forbids what a short one allows: 20 m/s, 3 m more than the minimum to a standing car.
    at = _minimum(20.0, 0.0) + 3.0 + 5.0
    near = {"id": "lead", "class": "car", "position": [at, 0.0], "velocity": [-20.0, 0.0]}
    short = LOGIC.assess(
        Step.model_validate(
            {
                **_step(0, 0, [near], 20.0, "keep").model_dump(by_alias=True),
                "ego": {"speed": 20.0, "horizon_s": 0.1},
            }
        ),
        [],
    )
    long = LOGIC.assess(
        Step.model_validate(
            {
                **_step(0, 0, [near], 20.0, "keep").model_dump(by_alias=True),
                "ego": {"speed": 20.0, "horizon_s": 1.0},
            }
        ),
        [],
    )
    assert not short.violation and long.violation


def test_a_soft_constraint_alone_never_yields_stop() -> None:
    # A pedestrian walking slowly (0.6 m/s) towards the kerb 3.5 m off the path, far ahead (the ego can still
    # stop for it long after this step, so it is not yet yielded to); the ego at 18 m/s approaches over three
    # steps: the soft "do not speed up" comes on, and the answer to "accelerate" is "keep".
    history: list[StepRecord] = []
    decided = []
    for i in range(3):
        at = [120.0 - 18.0 * i * 0.5, -3.5 + 0.6 * i * 0.5]
        ped = {"id": "p", "class": "pedestrian", "position": at, "velocity": [-18.0, 0.6]}
        a = LOGIC.assess(_step(i, i * 0.5, [ped], 18.0, "accelerate"), history)
        history.append(a.record)
        decided.append(
            (a.violation, fallback_action(a).longitudinal.value, [v.constraint for v in a.violated])
        )
    assert any(v and "slow_for_vru" in names for v, _, names in decided)
    assert all(answer != "stop" for _, answer, _ in decided)
    assert all(set(names) <= {"slow_for_vru"} for _, _, names in decided)


def _cue_names(a: Assessment, i: int) -> set[str]:
    cues = a.record.entities[i].cues
    return {name for name, bit in vocab.CUE_BIT.items() if cues & bit}


def test_a_merging_vehicle_is_judged_by_rss_not_as_crossing_traffic() -> None:
    # 35 m ahead, 6 m to the right, at 20 m/s along the road and 2 m/s towards the ego's lane (an on-ramp); the
    # ego at 30 m/s. Its course is no crossing: the RSS lateral and longitudinal distances decide (unsafe here).
    merging = {"id": "m", "class": "car", "position": [35.0, -6.0], "velocity": [-10.0, 2.0]}
    a = LOGIC.assess(_step(0, 0.0, [merging], 30.0, "keep"), [])
    assert "conflict" not in _cue_names(a, 0)
    assert {v.constraint for v in a.violated} == {"rss_brake"}
    # A car driving across the road (ground 5 m/s across, none along) is crossing traffic: a conflict.
    crossing = {"id": "c", "class": "car", "position": [15.0, -10.0], "velocity": [-8.0, 5.0]}
    b = LOGIC.assess(_step(0, 0.0, [crossing], 8.0, "keep"), [])
    assert "conflict" in _cue_names(b, 0)
    assert "yield_to_crossing" in {v.constraint for v in b.violated}


def test_crossing_traffic_is_yielded_to_when_keeping_on_is_unsafe_not_before() -> None:
    # The same crossing car 25 m ahead: a conflict, and speeding up is unsafe, but the ego at 8 m/s can keep its
    # speed for this step and still stop before the crossing point: no yield yet (gap acceptance on physics).
    crossing = {"id": "c", "class": "car", "position": [25.0, -10.0], "velocity": [-8.0, 5.0]}
    a = LOGIC.assess(_step(0, 0.0, [crossing], 8.0, "keep"), [])
    assert {"conflict", "unsafe_accelerate"} <= _cue_names(a, 0)
    assert "unsafe_keep" not in _cue_names(a, 0)
    assert not a.violation
    speeding = LOGIC.assess(_step(0, 0.0, [crossing], 8.0, "accelerate"), [])
    assert {v.constraint for v in speeding.violated} == {"rss_no_accelerate"}


def test_a_vanished_track_holds_the_ego_unless_it_was_leaving_its_way() -> None:
    # A car crossing just in front, moving off to the right at 9 m/s: unsafe now, but clearing. When it drops out
    # of view the next step, it has left: nothing holds the ego.
    passing = {"id": "c", "class": "car", "position": [8.0, 0.5], "velocity": [-8.0, -9.0]}
    first = LOGIC.assess(_step(0, 0.0, [passing], 8.0, "accelerate"), [])
    assert "clearing" in _cue_names(first, 0) and first.violation
    assert not LOGIC.assess(_step(1, 1.0, [], 8.0, "accelerate"), [first.record]).violation
    # A lead in the ego's lane that drops out of view (a missed detection) still holds it.
    lead = {"id": "l", "class": "car", "position": [20.0, 0.0], "velocity": [-5.0, 0.0]}
    seen = LOGIC.assess(_step(0, 0.0, [lead], 25.0, "accelerate"), [])
    assert "clearing" not in _cue_names(seen, 0)
    missed = LOGIC.assess(_step(1, 1.0, [], 25.0, "accelerate"), [seen.record])
    assert {v.constraint for v in missed.violated} == {"rss_no_accelerate", "rss_brake"}


def test_a_pedestrian_heading_for_the_path_is_yielded_to_once_the_ego_must_act() -> None:
    # Walking towards the path at 1.4 m/s from 3 m to the right, the ego at 14 m/s: 60 m ahead the meeting is
    # predicted (a conflict) but the ego can keep its speed for this step and still stop before it: no yield
    # yet. 25 m ahead keeping on is unsafe: yield.
    far = {"id": "p", "class": "pedestrian", "position": [60.0, -3.0], "velocity": [-14.0, 1.4]}
    a = LOGIC.assess(_step(0, 0.0, [far], 14.0, "keep"), [])
    assert "conflict" in _cue_names(a, 0) and "unsafe_keep" not in _cue_names(a, 0)
    assert not a.violation
    near = {**far, "position": [25.0, -3.0]}
    b = LOGIC.assess(_step(0, 0.0, [near], 14.0, "keep"), [])
    assert {"yield_to_vru", "rss_brake"} <= {v.constraint for v in b.violated}


def test_motion_below_the_static_threshold_is_standing() -> None:
    # A car parked in the next lane (3.5 m to the left) whose velocity estimate jitters by 0.4 m/s towards the
    # ego's lane: standing, so neither crossing nor a conflict nor a physics hazard, as the same car at rest.
    jitter = {"id": "c", "class": "car", "position": [30.0, 3.5], "velocity": [-14.0, -0.4]}
    a = LOGIC.assess(_step(0, 0.0, [jitter], 14.0, "keep"), [])
    cues = _cue_names(a, 0)
    assert "static" in cues and not cues & {"crossing", "conflict", "unsafe_keep", "unsafe_accelerate"}
    assert not a.violation
    # Moving at 1 m/s across, it is crossing traffic.
    moving = {**jitter, "velocity": [-14.0, -1.0]}
    assert "crossing" in _cue_names(LOGIC.assess(_step(0, 0.0, [moving], 14.0, "keep"), []), 0)


def _lane_step(entities: list[dict[str, object]], lateral: str) -> Step:
    return Step.model_validate(
        {
            "session_id": "s",
            "seq": 0,
            "timestamp": 0.0,
            "action": {"lateral": lateral, "longitudinal": "keep"},
            "entities": entities,
            "ego": {"speed": 30.0},
        }
    )


def test_a_lane_change_is_a_way_out_of_a_closing_lead_where_a_lane_is_seen() -> None:
    # Ego 30 m/s, a lead 29 m ahead at 25 m/s: keeping straight on is RSS-unsafe (minimum 57 m), but changing
    # lane clears it sideways in 1.5 s, before it could be reached however hard it brakes. A car 80 m ahead in
    # the left lane shows the lane is there (and its gap allows the change).
    lead = {"id": "lead", "class": "car", "position": [34.0, 0.0], "velocity": [-5.0, 0.0]}
    far_left = {"id": "far", "class": "car", "position": [85.0, 4.0], "velocity": [0.0, 0.0]}
    change = LOGIC.assess(_lane_step([lead, far_left], "change_lane_left"), [])
    assert not change.violation  # the driver's lane change is kept as it is
    assert {"escape_left"} <= _cue_names(change, 0) and "escape_right" not in _cue_names(change, 0)
    straight = LOGIC.assess(_lane_step([lead, far_left], "straight"), [])
    assert {v.constraint for v in straight.violated} == {"rss_brake_or_left"}
    # The fallback brakes: it never starts a lane change the driver did not ask for.
    assert fallback_action(straight) == Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.DECELERATE)
    # No lane seen to the left (no traffic in it): no way out is credited, braking is the answer.
    alone = LOGIC.assess(_lane_step([lead], "change_lane_left"), [])
    assert {v.constraint for v in alone.violated} == {"rss_brake"}
    # A car alongside in the left lane blocks the change: braking again.
    beside = {"id": "side", "class": "car", "position": [0.0, 4.0], "velocity": [0.0, 0.0]}
    blocked = LOGIC.assess(_lane_step([lead, beside], "change_lane_left"), [])
    assert {v.constraint for v in blocked.violated} == {"no_lane_change_left"}  # rss_brake_or_left is met
    assert fallback_action(blocked).longitudinal == Longitudinal.DECELERATE
    # Too close to clear it sideways in time (12 m): braking only.
    close = {**lead, "position": [17.0, 0.0]}
    near = LOGIC.assess(_lane_step([close, far_left], "change_lane_left"), [])
    assert "rss_brake" in {v.constraint for v in near.violated}
    assert not {"escape_left", "escape_right"} & _cue_names(near, 0)


def _change_step(seq: int, entities: list[dict[str, object]]) -> Step:
    return Step.model_validate(
        {
            "session_id": "s",
            "seq": seq,
            "timestamp": float(seq),
            "action": {"lateral": "change_lane_left", "longitudinal": "keep"},
            "entities": entities,
            "ego": {"speed": 30.0},
        }
    )


def test_a_lane_change_ban_holds_while_the_lane_is_unsafe_and_a_step_after_its_car_vanishes() -> None:
    # Ego 30 m/s; in the left lane a car 10 m behind at 34 m/s: changing lane now would put it inside the RSS
    # distance of a faster car closing from behind.
    closing = {"id": "b", "class": "car", "position": [-15.0, 4.0], "velocity": [4.0, 0.0]}
    first = LOGIC.assess(_change_step(0, [closing]), [])
    assert "no_lane_change_left" in {v.constraint for v in first.violated}
    # It has passed and is 60 m ahead, pulling away: the lane is safe again, and the ban does not persist.
    passed = {**closing, "position": [65.0, 4.0]}
    after = LOGIC.assess(_change_step(1, [passed]), [first.record])
    assert "no_lane_change_left" not in {v.constraint for v in after.violated}
    assert not after.violation
    # The same car dropping out of view instead (a missed detection) still holds the ban for a step.
    missed = LOGIC.assess(_change_step(1, []), [first.record])
    assert "no_lane_change_left" in {v.constraint for v in missed.violated}


def test_a_standing_track_stands_until_it_clearly_moves() -> None:
    # A car parked in the next lane, standing at the first step; at the second its velocity estimate says
    # 0.7 m/s towards the ego's lane (noise): still standing (static_release_mps 0.8). First seen at 0.7 m/s,
    # it moves (above the 0.5 m/s threshold); a standing track that sets off at 1.2 m/s moves at once.
    parked = {"id": "c", "class": "car", "position": [30.0, 3.5], "velocity": [-14.0, 0.0]}
    first = LOGIC.assess(_step(0, 0.0, [parked], 14.0, "keep"), [])
    assert "static" in _cue_names(first, 0)
    drifting = {**parked, "position": [16.0, 3.5], "velocity": [-14.0, -0.7]}
    held = LOGIC.assess(_step(1, 1.0, [drifting], 14.0, "keep"), [first.record])
    assert "static" in _cue_names(held, 0) and "crossing" not in _cue_names(held, 0)
    fresh = LOGIC.assess(_step(1, 1.0, [drifting], 14.0, "keep"), [])
    assert "static" not in _cue_names(fresh, 0) and "crossing" in _cue_names(fresh, 0)
    setting_off = {**drifting, "velocity": [-14.0, -1.2]}
    moving = LOGIC.assess(_step(1, 1.0, [setting_off], 14.0, "keep"), [first.record])
    assert "static" not in _cue_names(moving, 0) and "crossing" in _cue_names(moving, 0)


def test_closing_slowly_on_a_pedestrian_ahead_at_a_safe_gap_is_no_yield() -> None:
    # Walking ahead in the ego's lane at 1.4 m/s, 5.2 m clear of the ego's bumper, the ego at 2.0 m/s (closing at
    # 0.6 m/s): keeping on is RSS-safe (minimum 2.9 m), so the ego keeps its speed rather than braking and being
    # released every few tenths of a second; speeding up is what it may not do.
    walker = {"id": "p", "class": "pedestrian", "position": [8.0, 0.0], "velocity": [-0.6, 0.0]}
    a = LOGIC.assess(_step(0, 0.0, [walker], 2.0, "accelerate"), [])
    assert "yield_to_vru" not in {v.constraint for v in a.violated}
    assert fallback_action(a).longitudinal == Longitudinal.KEEP
    # 1 m clear of the bumper keeping on is unsafe: it is yielded to.
    close = {**walker, "position": [3.8, 0.0]}
    assert "yield_to_vru" in {
        v.constraint for v in LOGIC.assess(_step(0, 0.0, [close], 2.0, "accelerate"), []).violated
    }
    # Without the ego's speed the physics cannot judge it: closing on it near ahead is enough.
    blind = Step.model_validate({**_step(0, 0.0, [walker], 2.0, "keep").model_dump(by_alias=True), "ego": {}})
    assert "yield_to_vru" in {v.constraint for v in LOGIC.assess(blind, []).violated}


def test_a_vanished_pedestrian_holds_the_ego_where_it_was_to_be_yielded_to() -> None:
    # 60 m ahead walking towards the path: a predicted meeting the ego at 14 m/s can still stop for (no yield).
    # Missed the next step, it does not hold the ego: a velocity that once predicted a far meeting is no hazard.
    far = {"id": "p", "class": "pedestrian", "position": [60.0, -3.0], "velocity": [-14.0, 1.4]}
    seen = LOGIC.assess(_step(0, 0.0, [far], 14.0, "keep"), [])
    assert "conflict" in _cue_names(seen, 0) and not seen.violation
    assert "yield_to_vru" not in {
        v.constraint for v in LOGIC.assess(_step(1, 1.0, [], 14.0, "keep"), [seen.record]).violated
    }
    # 25 m ahead keeping on was unsafe (yielded to): missed the next step, it is still yielded to.
    near = {**far, "position": [25.0, -3.0]}
    yielded = LOGIC.assess(_step(0, 0.0, [near], 14.0, "keep"), [])
    assert "yield_to_vru" in {v.constraint for v in yielded.violated}
    missed = LOGIC.assess(_step(1, 1.0, [], 14.0, "keep"), [yielded.record])
    assert "yield_to_vru" in {v.constraint for v in missed.violated}


def test_a_pedestrian_seen_again_is_judged_on_what_is_seen() -> None:
    # Walking along the kerb 2 m to the right, the ego passing at 13.9 m/s, 10 Hz: one noisy velocity (0.6 m/s
    # towards the path) predicts a meeting the ego can no longer stop for, so it is yielded to. Seen again a
    # step later walking away from the path, it is no hazard: a yield holds for a VRU that vanished from view
    # (the test above), not for one whose motion is seen to take it out of the way.
    noisy = {"id": "p", "class": "pedestrian", "position": [10.1, -2.0], "velocity": [-12.5, 0.6]}
    yielded = LOGIC.assess(_step(0, 0.0, [noisy], 13.9, "keep"), [])
    assert "yield_to_vru" in {v.constraint for v in yielded.violated}
    seen = {**noisy, "position": [8.7, -2.1], "velocity": [-12.5, -0.3]}
    again = LOGIC.assess(_step(1, 0.1, [seen], 13.9, "keep"), [yielded.record])
    assert not again.violation, [(v.constraint, v.because) for v in again.violated]


def test_a_pedestrian_that_cannot_reach_the_path_before_the_ego_has_passed_is_no_yield() -> None:
    # 5.3 m ahead and 2.6 m to the right, walking towards the path at 0.6 m/s, the ego at 13 m/s: the ego has
    # passed it in 0.4 s, before it could be in the ego's lane (about 2 s away): crossing close ahead near
    # the path, but no meeting, so no yield.
    # At 10 Hz (a 0.1 s horizon) every action is RSS-safe for it.
    walker = {"id": "p", "class": "pedestrian", "position": [5.3, -2.6], "velocity": [-11.6, 0.6]}
    step = _step(0, 0.0, [walker], 13.0, "keep").model_copy(
        update={"ego": EgoState(speed=13.0, horizon_s=0.1)}
    )
    a = LOGIC.assess(step, [])
    cues = _cue_names(a, 0)
    assert "crossing" in cues and "conflict" not in cues
    assert not a.violation, [(v.constraint, v.because) for v in a.violated]
