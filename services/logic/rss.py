"""Physics of the safety predicates: RSS safe distances and the check of each candidate action over its horizon.

The distances are those of Responsibility-Sensitive Safety: S. Shalev-Shwartz, S. Shammah, A. Shashua, "On a
Formal Model of Safe and Scalable Self-driving Cars", arXiv:1708.06374 (2017; v6, 2018):

- *safe longitudinal distance, same direction* (Definition 1): a rear car at v_r behind a front car at v_f,
  the rear car accelerating at most a_max,accel during its response time ρ and then braking at least
  a_min,brake, the front car braking at most a_max,brake:
  ``d_min = [v_r ρ + ½ a_max,accel ρ² + (v_r + ρ a_max,accel)² / (2 a_min,brake) − v_f² / (2 a_max,brake)]+``
- *safe longitudinal distance, opposite directions* (Definition 2): c1 at v1 in its correct lane, c2 at |v2|
  coming towards it, each accelerating during ρ and then braking (c1 at a_min,brake,correct, c2 at a_min,brake):
  ``d_min = (v1 + v1,ρ)/2 ρ + v1,ρ² / (2 a_min,brake,correct) + (|v2| + v2,ρ)/2 ρ + v2,ρ² / (2 a_min,brake)``
  with v1,ρ = v1 + ρ a_max,accel and v2,ρ = |v2| + ρ a_max,accel.
- *safe lateral distance* (the paper's lateral definition): c1 left of c2, lateral velocities v1, v2 (positive
  towards c2's side, i.e. to the right), lateral acceleration at most a_lat,max,accel during ρ, then lateral
  braking at least a_lat,min,brake, plus a fluctuation margin μ:
  ``d_min = μ + [(2 v1 + ρ a)/2 ρ + (v1 + ρ a)² / (2 b) − ((2 v2 − ρ a)/2 ρ − (v2 − ρ a)² / (2 b))]+``

Beyond the paper: a decision holds until the next step, so each candidate action is applied for that horizon
(the step interval) and the state it leads to is checked; an action is unsafe for an entity when, at some time
within the horizon, the predicted longitudinal gap falls below the RSS minimum while the lateral distance is
below its own minimum (RSS calls a situation dangerous only when both are). The entity is predicted at its
current velocity, the ego under the action's acceleration (stopping at 0 m/s). Where the gap is already below
the minimum, an action is unsafe unless it shrinks the shortfall over the horizon (a discrete stand-in for RSS's
proper response). The lateral distance is RSS's for traffic moving along the ego's path; crossing traffic (moving
at more than a lane-following angle to the path, ``lane_following_tan``) counts where its predicted place is,
and the ego must be able to stop short of that place (Definition 1 with a front car that stops at once; Definition
2 is for cars driving towards each other along a lane). A ``min_gap_m`` (standstill distance, as
in Intel's ad-rss-lib ``min_longitudinal_safety_distance``) is added to every longitudinal minimum, so a standing
ego is not allowed to creep into a standing car.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

# How many points of the horizon are checked (its end included): the gap of two constant-acceleration motions
# minus a smooth minimum has one extremum at most, so a few points find a violation that only occurs inside.
_SAMPLES: Final = 4


@dataclass(frozen=True, slots=True)
class RssParameters:
    """The RSS parameters (names follow the paper) and the ego's action model."""

    response_time_s: float  # ρ
    accel_max: float  # a_max,accel (m/s²) during ρ
    brake_min: float  # a_min,brake: the braking the ego (or the rear car) is sure to achieve
    brake_max: float  # a_max,brake: the hardest braking the front car may do
    brake_min_correct: float  # a_min,brake,correct: the car in its correct lane, opposite directions
    lat_accel_max: float  # a_lat,max,accel during ρ
    lat_brake_min: float  # a_lat,min,brake
    lat_margin_m: float  # μ, the lateral fluctuation margin
    min_gap_m: float  # standstill distance added to every longitudinal minimum
    # The ego's action model: the longitudinal acceleration (m/s²) of each action, and the lateral speed of a
    # lane change.
    accelerate: float
    keep: float
    decelerate: float
    stop: float
    lane_change_mps: float
    accelerate_hold_s: float  # after 'accelerate', the speed reached must be safe to hold this long
    # Traffic moving at more than this tangent of an angle to the ego's path is not following a lane beside it:
    # crossing traffic, judged where it will be (RSS's lateral distance is made for lane-aligned motion).
    lane_following_tan: float = 1.0


def longitudinal_same_direction(v_rear: float, v_front: float, p: RssParameters) -> float:
    """Definition 1: the safe distance (m) from a rear car at ``v_rear`` to a front car at ``v_front``."""
    return max(_rear_same(v_rear, p) - v_front * v_front / (2.0 * p.brake_max), 0.0)


def longitudinal_opposite(v_correct: float, v_other: float, p: RssParameters) -> float:
    """Definition 2: the safe distance (m) between a car at ``v_correct`` in its correct lane and one coming
    towards it at ``|v_other|``."""
    return _rear_opposite(v_correct, p) + _front_opposite(v_other, p)


def lateral(v_left: float, v_right: float, p: RssParameters) -> float:
    """The safe lateral distance (m) between c1 (left) and c2 (right), lateral velocities positive to the right:
    ``v_left`` > 0 means c1 moves towards c2, ``v_right`` > 0 means c2 moves away from c1."""
    rho, a, b = p.response_time_s, p.lat_accel_max, p.lat_brake_min
    v1r, v2r = v_left + rho * a, v_right - rho * a
    d = (
        (v_left + v1r) / 2.0 * rho
        + v1r * v1r / (2.0 * b)
        - ((v_right + v2r) / 2.0 * rho - v2r * v2r / (2.0 * b))
    )
    return p.lat_margin_m + max(d, 0.0)


def time_headway(gap_m: float, ego_speed: float) -> float:
    """Time headway (s): the bumper gap over the ego speed (infinite at standstill)."""
    return gap_m / ego_speed if ego_speed > 1e-6 else math.inf


@dataclass(frozen=True, slots=True)
class Body:
    """An entity's extent: half its length and half its width (m)."""

    half_length: float
    half_width: float


class Relative:
    """An entity relative to the ego along the ego's path: ``s`` ahead (m, centre or nearest point as
    configured), ``d`` to the left, and its ground velocity along (``vs``) and across (``vd``) the path.

    A value: never changed once built. A plain class rather than a frozen dataclass because one is built for
    every entity of every step: mypyc compiles an ``__init__`` written out to native code, while a dataclass's
    generated one stays interpreted (and a frozen one sets each field through ``object.__setattr__``)."""

    __slots__ = ("s", "d", "vs", "vd")

    def __init__(self, s: float, d: float, vs: float, vd: float) -> None:
        self.s = s
        self.d = d
        self.vs = vs
        self.vd = vd

    def _key(self) -> tuple[float, float, float, float]:
        return (self.s, self.d, self.vs, self.vd)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Relative) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return f"Relative(s={self.s!r}, d={self.d!r}, vs={self.vs!r}, vd={self.vd!r})"


class LongitudinalVerdict:
    """The gap to an entity ahead and, per candidate longitudinal action, whether its horizon is unsafe.

    A value, never changed once built; a plain class for the reason given at :class:`Relative`."""

    __slots__ = ("gap_m", "minimum_now_m", "unsafe_now", "unsafe", "worst", "horizon_s")

    def __init__(
        self,
        gap_m: float,
        minimum_now_m: float,
        unsafe_now: bool,
        unsafe: tuple[bool, bool, bool, bool],  # accelerate, keep, decelerate, stop
        worst: tuple[tuple[float, float], ...],  # per action: (gap, RSS minimum) at its most critical time
        horizon_s: float,
    ) -> None:
        self.gap_m = gap_m
        self.minimum_now_m = minimum_now_m
        self.unsafe_now = unsafe_now
        self.unsafe = unsafe
        self.worst = worst
        self.horizon_s = horizon_s

    def _key(
        self,
    ) -> tuple[float, float, bool, tuple[bool, bool, bool, bool], tuple[tuple[float, float], ...], float]:
        return (self.gap_m, self.minimum_now_m, self.unsafe_now, self.unsafe, self.worst, self.horizon_s)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, LongitudinalVerdict) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return (
            f"LongitudinalVerdict(gap_m={self.gap_m!r}, minimum_now_m={self.minimum_now_m!r}, "
            f"unsafe_now={self.unsafe_now!r}, unsafe={self.unsafe!r}, worst={self.worst!r}, "
            f"horizon_s={self.horizon_s!r})"
        )


def _ego_motion(v0: float, a: float, t: float) -> tuple[float, float]:
    """Distance travelled and speed after ``t`` seconds at acceleration ``a`` from ``v0`` (no reversing)."""
    if a < 0.0 and v0 + a * t < 0.0:
        t_stop = v0 / -a
        return v0 * t_stop + 0.5 * a * t_stop * t_stop, 0.0
    return v0 * t + 0.5 * a * t * t, v0 + a * t


def _rear_same(v: float, p: RssParameters) -> float:
    """The rear car's part of Definition 1 (everything but the front car's braking distance)."""
    rho = p.response_time_s
    v_rho = v + rho * p.accel_max
    return v * rho + 0.5 * p.accel_max * rho * rho + v_rho * v_rho / (2.0 * p.brake_min)


def _rear_opposite(v: float, p: RssParameters) -> float:
    """The correct-lane car's part of Definition 2."""
    rho = p.response_time_s
    v = max(v, 0.0)
    v_rho = v + rho * p.accel_max
    return (v + v_rho) / 2.0 * rho + v_rho * v_rho / (2.0 * p.brake_min_correct)


def _front_opposite(v_other: float, p: RssParameters) -> float:
    """The oncoming car's part of Definition 2."""
    rho = p.response_time_s
    v2 = abs(v_other)
    v_rho = v2 + rho * p.accel_max
    return (v2 + v_rho) / 2.0 * rho + v_rho * v_rho / (2.0 * p.brake_min)


@dataclass(frozen=True, slots=True)
class EgoKinematics:
    """The ego under each longitudinal action over one horizon, and the ego's parts of the RSS distances at
    each sampled time: worked out once per step and shared by every entity of it."""

    speed: float
    horizon_s: float
    times: tuple[float, ...]
    dist: tuple[tuple[float, ...], ...]  # per action (accelerate, keep, decelerate, stop), per time
    speeds: tuple[tuple[float, ...], ...]
    rear_same: tuple[tuple[float, ...], ...]
    rear_opposite: tuple[tuple[float, ...], ...]
    rear_same_now: float
    rear_opposite_now: float
    lateral_still: float  # RSS lateral minimum for two laterally still bodies
    lateral_lane_change: float  # the same with the ego moving towards the other at its lane-change speed
    # The lane change's sampled times (the horizon's, then the response time after it) with the ego's lateral
    # move by then at the lane-change speed (before the lane width caps it).
    lane_change: tuple[tuple[float, float], ...]
    # The same values as above at the horizon's end under 'accelerate' (and 'stop''s travel), as plain floats:
    # the first test of every entity reads them, and a float field is read without unpacking two tuples.
    accel_end_speed: float
    accel_end_dist: float
    accel_end_rear_same: float
    accel_end_rear_opposite: float
    stop_end_dist: float


def action_accelerations(p: RssParameters) -> tuple[float, float, float, float]:
    """The ego's acceleration under accelerate, keep, decelerate and stop (the order of every per-action tuple)."""
    return (p.accelerate, p.keep, p.decelerate, p.stop)


def ego_kinematics(ego_speed: float, horizon_s: float, p: RssParameters) -> EgoKinematics:
    times = tuple(horizon_s * (i + 1) / _SAMPLES for i in range(_SAMPLES))
    dist, speeds, same, opposite = [], [], [], []
    for a in action_accelerations(p):
        motion = [_ego_motion(ego_speed, a, t) for t in times]
        dist.append(tuple(m[0] for m in motion))
        speeds.append(tuple(m[1] for m in motion))
        same.append(tuple(_rear_same(m[1], p) for m in motion))
        opposite.append(tuple(_rear_opposite(m[1], p) for m in motion))
    return EgoKinematics(
        ego_speed,
        horizon_s,
        times,
        tuple(dist),
        tuple(speeds),
        tuple(same),
        tuple(opposite),
        _rear_same(ego_speed, p),
        _rear_opposite(ego_speed, p),
        lateral(0.0, 0.0, p),
        lateral(p.lane_change_mps, 0.0, p),
        tuple((t, p.lane_change_mps * t) for t in (*times, horizon_s + p.response_time_s)),
        speeds[0][-1],
        dist[0][-1],
        same[0][-1],
        opposite[0][-1],
        dist[3][-1],
    )


# Not Final: a compiled default argument cannot read a Final tuple (mypyc raises NameError at the call).
_NO_MARGINS: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


def longitudinal_check(
    kin: EgoKinematics,
    rel: Relative,
    body: Body,
    ego_body: Body,
    p: RssParameters,
    release_margins_m: tuple[float, float, float, float] = _NO_MARGINS,
    lateral_always: bool = False,
    crossing: bool = False,
) -> LongitudinalVerdict | None:
    """The RSS check of an entity ahead (``rel.s`` > 0) for each longitudinal action over the horizon, or None
    when the entity is not ahead, or at no time of the horizon laterally too close to matter.

    An action is unsafe when the gap it leads to falls below the RSS minimum at some time in (0, horizon]
    (for 'accelerate': or when the speed it reaches could not be held for ``accelerate_hold_s`` more); when
    the gap is already below the minimum now, an action is unsafe unless it shrinks the shortfall over the
    horizon (it restores the safe distance, as RSS's proper response does). ``release_margins_m`` raise the
    minimum per action (hysteresis: an action found unsafe at the previous step stays unsafe until the gap
    clears the minimum by this much). ``lateral_always`` skips the lateral test (an obstacle known to be on
    the ego's path, such as a predicted conflict point). ``crossing``: the entity is known not to follow a lane
    beside the ego's (it is farther from the ego's route than a neighbouring lane), so it is judged as crossing
    traffic whatever its angle to the path: only its predicted place counts, not RSS's lateral distance.
    Where the ego under an action is wholly past the entity (all of it behind the ego's rear) by the time the
    entity comes laterally close, a sampled time at which it is still wholly past does not count for that
    action: the entity is no front car then (a car crossing behind the ego is the rear car of RSS)."""
    s0, d0, vs, vd = rel.s, rel.d, rel.vs, rel.vd
    if s0 <= 0.0:
        return None
    # Hot path (every entity ahead, every step): max(x, 0.0) is written ``0.0 if x < 0.0 else x`` (the same value,
    # -0.0 included), and what repeats across actions and sampled times is worked out once.
    times = kin.times
    last = len(times) - 1
    horizon = kin.horizon_s
    clearance = body.half_length + ego_body.half_length
    # Definition 2 is for cars driving towards each other along a lane; traffic crossing the path (moving at
    # more than the lane-following angle to it) is a place the ego must be able to stop short of, whatever it
    # does along the path: Definition 1 with a front car that stops at once.
    parallel = lateral_always or (not crossing and abs(vd) <= p.lane_following_tan * abs(vs))
    oncoming = vs < 0.0 and parallel
    front = 0.0 if vs < 0.0 else vs * vs / (2.0 * p.brake_max)
    hold = p.accelerate_hold_s
    min_gap = p.min_gap_m
    # Clearly safe for every action (the fastest ego, the largest minimum, the largest margin): done.
    faster = kin.accel_end_speed - vs
    closing = kin.accel_end_dist - vs * horizon + (0.0 if faster < 0.0 else faster) * hold
    if oncoming:
        front_oncoming = _front_opposite(vs, p)
        need = kin.accel_end_rear_opposite + front_oncoming
    else:
        need = kin.accel_end_rear_same - front
        if need < 0.0:
            need = 0.0
    # The largest release margin (max() of a tuple, written out: a call and an iterator fewer).
    m0, m1, m2, m3 = release_margins_m
    widest = m0 if m0 >= m1 else m1
    if m2 > widest:
        widest = m2
    if m3 > widest:
        widest = m3
    if s0 - clearance - (0.0 if closing < 0.0 else closing) > need + min_gap + widest:
        return None
    # When the entity comes laterally close (0: it is now; a conflict point always is). Only an ego already
    # wholly past it by then has passed it clear of its corridor; one that drew past it while it was close (or
    # between two sampled times) has not.
    enters = 0.0
    if lateral_always:
        # A conflict point is in the way while the entity crosses it, not after: no room to hold a speed is
        # asked for (the entity is gone by then).
        close_now, hold_close = True, False
        close = [True] * len(times)
    else:
        # The entity's speed towards the ego's centre line (the ego going straight) sets its RSS lateral
        # minimum, constant over the horizon; the lateral gap is linear in time. RSS's lateral distance is made
        # for cars moving along lanes: for crossing traffic (at more than the lane-following angle to the path)
        # only its predicted place counts, with the lateral margin of still bodies.
        towards = -vd if d0 > 0.0 else vd
        lat = lateral(towards, 0.0, p) if towards > 0.0 and parallel else kin.lateral_still
        limit = lat + body.half_width + ego_body.half_width
        d_end = d0 + vd * horizon
        if abs(d0) >= limit and abs(d_end) >= limit and (d0 > 0.0) == (d_end > 0.0):
            return None  # beside the ego's corridor for the whole horizon
        close_now = abs(d0) < limit
        if close_now and not parallel and leaves_corridor(kin, s0 - clearance, vs, d0, vd, limit, p):
            return None  # crossing traffic on its way out of the corridor before the ego could get there
        if not close_now and abs(vd) > 1e-9:
            enters = (abs(d0) - limit) / abs(vd)  # (moving away, it is never close: no sampled time counts)
        close = []
        for t in times:
            close.append(abs(d0 + vd * t) < limit)
        hold_close = abs(d0 + vd * (horizon + hold)) < limit  # still in the way once the speed is held
    if oncoming:
        front, rears, rear_now, same = front_oncoming, kin.rear_opposite, kin.rear_opposite_now, False
    else:
        rears, rear_now, same = kin.rear_same, kin.rear_same_now, True
    gap_now = s0 - clearance
    passed = -2.0 * clearance  # a gap below this: the entity is wholly behind the ego's rear
    if same:
        min_now = rear_now - front
        if min_now < 0.0:
            min_now = 0.0
        min_now += min_gap
    else:
        min_now = rear_now + front + min_gap
    unsafe_now = close_now and gap_now < min_now
    any_close = True in close
    # Only the sampled times where the entity is laterally close can be critical; the end of the horizon
    # also counts for the shortfall's change (unsafe now) and for holding the speed reached (accelerate).
    # (Plain loops: a comprehension costs a call of its own, a measured share here.)
    ahead: list[float] = []  # the entity keeps its velocity
    inner: list[int] = []
    for k, t in enumerate(times):
        ahead.append(s0 + vs * t)
        if close[k] and k < last:
            inner.append(k)
    close_end = close[last]
    held_speed = vs - kin.accel_end_speed
    dists = kin.dist
    unsafe: list[bool] = []
    worst: list[tuple[float, float]] = []
    for i in range(4):
        margin = release_margins_m[i]
        dist, rear = dists[i], rears[i]
        worst_deficit = -math.inf
        crit = (gap_now, min_now + margin) if unsafe_now else (math.inf, 0.0)
        # Wholly past it when it comes close: from then on, a time the ego is still wholly past it does not count.
        past = (
            enters > 0.0
            and s0 + vs * enters - _ego_motion(kin.speed, action_accelerations(p)[i], enters)[0] - clearance
            < passed
        )
        for k in inner:
            gap = ahead[k] - dist[k] - clearance
            if past and gap < passed:
                continue  # the ego is past it by then (wholly ahead of it): not a front car to stop short of
            if same:
                need = rear[k] - front
                need = (0.0 if need < 0.0 else need) + min_gap + margin
            else:
                need = rear[k] + front + min_gap + margin
            deficit = need - gap
            if deficit > worst_deficit:
                worst_deficit = deficit
                if not unsafe_now:
                    crit = (gap, need)
        end_deficit = 0.0
        gap = ahead[last] - dist[last] - clearance
        if (close_end or unsafe_now) and not (past and gap < passed):
            if same:
                need = rear[last] - front
                need = (0.0 if need < 0.0 else need) + min_gap + margin
            else:
                need = rear[last] + front + min_gap + margin
            end_deficit = need - gap
            if i == 0 and close_end and hold_close:
                # Speeding up must leave room to hold the speed reached for a while longer behind an entity
                # that stays in the way: without it a driver that always asks to accelerate would be let
                # through, braked, and let through again.
                held = gap + held_speed * hold
                if need - held > worst_deficit:
                    worst_deficit = need - held
                    if not unsafe_now:
                        crit = (held, need)
            if close_end and end_deficit > worst_deficit:
                worst_deficit = end_deficit
                if not unsafe_now:
                    crit = (gap, need)
        if unsafe_now:
            deficit_now = min_now + margin - gap_now
            bad = not (any_close and worst_deficit <= deficit_now and end_deficit < deficit_now - 1e-6)
        else:
            bad = worst_deficit > 0.0
        unsafe.append(bad)
        worst.append(crit)
    return LongitudinalVerdict(
        gap_now,
        min_now,
        unsafe_now,
        (unsafe[0], unsafe[1], unsafe[2], unsafe[3]),
        tuple(worst),
        horizon,
    )


def leaves_corridor(
    kin: EgoKinematics, gap_m: float, vs: float, d: float, vd: float, limit: float, p: RssParameters
) -> bool:
    """Whether crossing traffic now in the ego's corridor (``|d|`` < ``limit``, moving across it at ``vd``)
    leaves it even if it brakes as hard as it may (a_max,brake, the front car's worst case of Definition 1)
    before the ego, speeding up (its 'accelerate' action), could close the gap ``gap_m`` to the standstill
    distance. A car crossing at 16 m/s is through a 3 m corridor in a fifth of a second: it is a place to stop
    short of only while it is in the way."""
    if abs(vd) < 1e-6:
        return False
    out = limit - (d if vd > 0.0 else -d)  # how far it still has to go, in its direction of motion
    speed, b = abs(vd), p.brake_max
    if speed * speed < 2.0 * b * out:
        return False  # braking hard, it could stop in the corridor
    t_exit = (speed - math.sqrt(speed * speed - 2.0 * b * out)) / b
    ego, _ = _ego_motion(kin.speed, p.accelerate, t_exit)
    return gap_m + min(vs, 0.0) * t_exit - ego >= p.min_gap_m


def lane_change_unsafe(
    kin: EgoKinematics,
    rel: Relative,
    body: Body,
    ego_body: Body,
    side: int,
    lane_width_m: float,
    p: RssParameters,
) -> tuple[float, float] | None:
    """Whether changing one lane to ``side`` (+1 left, -1 right) at constant speed would, within the horizon
    and the response time after it, bring the ego within the RSS distances of the entity: (gap, minimum) of the
    violation, or None when the change is safe with respect to it. Vehicles ahead and behind count: behind,
    the entity is the rear car of Definition 1 (a faster car closing from behind in the target lane)."""
    s0, d0, vs, vd = rel.s, rel.d, rel.vs, rel.vd
    if d0 * side < 0.5 * lane_width_m - body.half_width:
        return None  # on the other side, or in the ego's own lane
    ego_speed = kin.speed
    clearance = body.half_length + ego_body.half_length
    v_other = 0.0 if vs < 0.0 else vs  # max(vs, 0.0)
    # The minimum ahead and the one behind are worked out where first needed (the same values either way).
    ahead_min = behind_min = math.nan
    # Clearly clear ahead or behind over the whole manoeuvre: done.
    span = kin.horizon_s + p.response_time_s
    if s0 >= 0.0:
        ahead_min = _ahead_minimum(kin, v_other, p)
        closing = ego_speed - vs
        if s0 - clearance - (0.0 if closing < 0.0 else closing) * span > ahead_min:
            return None
    else:
        behind_min = _behind_minimum(ego_speed, v_other, p)
        closing = vs - ego_speed
        if -s0 - clearance - (0.0 if closing < 0.0 else closing) * span > behind_min:
            return None
    width = body.half_width + ego_body.half_width
    lat_towards, lat_still = kin.lateral_lane_change, kin.lateral_still
    relative = vs - ego_speed
    for t, moved in kin.lane_change:  # committed to the manoeuvre until it responds
        ego_d = side * (lane_width_m if lane_width_m < moved else moved)  # side * min(moved, lane_width_m)
        s = s0 + relative * t
        d = d0 + vd * t - ego_d
        lat_min = lat_towards if side * d > 0.0 else lat_still
        if abs(d) - width >= lat_min:
            continue
        gap = abs(s) - clearance
        if s >= 0.0:
            if ahead_min != ahead_min:  # not yet worked out (NaN)
                ahead_min = _ahead_minimum(kin, v_other, p)
            minimum = ahead_min
        else:
            if behind_min != behind_min:
                behind_min = _behind_minimum(ego_speed, v_other, p)
            minimum = behind_min
        if gap < minimum:
            return gap, minimum
    return None


def _ahead_minimum(kin: EgoKinematics, v_other: float, p: RssParameters) -> float:
    """The ego as the rear car of Definition 1 behind an entity at ``v_other``, plus the standstill distance."""
    return max(kin.rear_same_now - v_other * v_other / (2.0 * p.brake_max), 0.0) + p.min_gap_m


def _behind_minimum(ego_speed: float, v_other: float, p: RssParameters) -> float:
    """The entity at ``v_other`` as the rear car of Definition 1 behind the ego, plus the standstill distance."""
    return max(_rear_same(v_other, p) - ego_speed * ego_speed / (2.0 * p.brake_max), 0.0) + p.min_gap_m


def lane_change_escape(
    kin: EgoKinematics,
    rel: Relative,
    body: Body,
    ego_body: Body,
    side: int,
    lane_width_m: float,
    p: RssParameters,
) -> bool:
    """Whether changing one lane to ``side`` (+1 left, -1 right) escapes an entity ahead that keeping straight
    on would come too close to: the ego, keeping its speed, moves sideways (at its lane-change speed, or faster
    where it is already moving away) until its body clears the entity's by the lateral margin μ, and however
    hard the entity brakes meanwhile (a_max,brake from now), the gap stays at least the standstill distance
    until then. RSS judges a situation dangerous only while the lateral distance is unsafe too; this is the
    lateral way out of it (the target lane itself is judged by :func:`lane_change_unsafe`). Only traffic moving
    along the path, in the same direction, can be escaped so."""
    if rel.s <= 0.0 or rel.vs < 0.0 or abs(rel.vd) > p.lane_following_tan * rel.vs:
        return False
    separating = max(p.lane_change_mps, -side * rel.vd)  # the entity's relative motion away counts
    t_clear = (side * rel.d + body.half_width + ego_body.half_width + p.lat_margin_m) / separating
    if t_clear <= 0.0:
        return True  # already clear of it sideways
    if t_clear > lane_width_m / p.lane_change_mps:
        return False  # not clear of it within one lane's move
    # The entity braking at a_max,brake (stopping, not reversing) and the ego keeping on: the gap is concave
    # in time, so its minimum over [0, t_clear] is at an end.
    gap_now = rel.s - body.half_length - ego_body.half_length
    t = min(t_clear, rel.vs / p.brake_max)
    entity = rel.vs * t - 0.5 * p.brake_max * t * t
    ego, _ = _ego_motion(kin.speed, p.keep, t_clear)
    return min(gap_now, gap_now + entity - ego) >= p.min_gap_m


def clearing(kin: EgoKinematics, rel: Relative, body: Body, ego_body: Body) -> bool:
    """Whether the entity will be out of the ego's way by the end of the horizon on its motion: wholly behind
    the ego, or moved off sideways, away from the ego's line, beyond the lateral margin of still bodies. The
    ego is taken at its shortest travel (the "stop" action), so an entity counts as behind only when it passes
    the ego however hard the ego brakes. A vehicle behind that is faster than the ego is coming up on it (in its
    lane, or in the lane it may change into), so being behind does not put it out of the way."""
    h = kin.horizon_s
    s_end = rel.s + rel.vs * h - kin.stop_end_dist
    if s_end < -(body.half_length + ego_body.half_length) and (rel.s > 0.0 or rel.vs <= kin.speed):
        return True
    d_end = rel.d + rel.vd * h
    limit = kin.lateral_still + body.half_width + ego_body.half_width
    return abs(d_end) >= limit and d_end * rel.vd > 0.0
