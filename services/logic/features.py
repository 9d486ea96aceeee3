"""Grounding of the environment and target predicates of one step: entities -> signatures, scene -> bits."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Final

import numpy as np
import numpy.typing as npt

from services.core.domain import VEHICLE_CLASSES, EgoState, Entity, EntityClass, Environment, Region
from services.logic import rss
from services.logic import vocabulary as vocab
from services.logic.settings import LogicSettings

_REGION_INDEX: Final = {r: i for i, r in enumerate(vocab.REGIONS)}
_CLASS_INDEX: Final = {c: i for i, c in enumerate(vocab.CLASSES)}
_CUE: Final = vocab.CUE_BIT
# Module constants: the hot path avoids dict lookups. (Final: compiled, they are read as C constants rather than
# looked up in the module's namespace.)
_EXISTS: Final = _CUE["exists"]
_NEAR: Final = _CUE["near"]
_ADJACENT: Final = _CUE["adjacent"]
_APPROACHING: Final = _CUE["approaching"]
_CLOSING_FAST: Final = _CUE["closing_fast"]
_AWAY: Final = _CUE["away"]
_L2R: Final = _CUE["crossing_left_to_right"] | _CUE["crossing"]
_R2L: Final = _CUE["crossing_right_to_left"] | _CUE["crossing"]
_CUTTING_IN: Final = _CUE["cutting_in"]
_STATIC: Final = _CUE["static"]
_IN_PATH: Final = _CUE["in_path"]
_NEAR_PATH: Final = _CUE["near_path"]
_CONFLICT: Final = _CUE["conflict"]
_SOON: Final = _CUE["soon"]
_RSS_UNSAFE: Final = _CUE["rss_unsafe"]
_SHORT_HEADWAY: Final = _CUE["short_headway"]
_UNKNOWN_MOTION: Final = _CUE["unknown_motion"]
_CLEARING: Final = _CUE["clearing"]
_UNSAFE_ACCELERATE: Final = _CUE["unsafe_accelerate"]
_UNSAFE_KEEP: Final = _CUE["unsafe_keep"]
_UNSAFE_DECELERATE: Final = _CUE["unsafe_decelerate"]
_UNSAFE_STOP: Final = _CUE["unsafe_stop"]
_ANY_UNSAFE_ACTION: Final = _UNSAFE_ACCELERATE | _UNSAFE_KEEP | _UNSAFE_DECELERATE | _UNSAFE_STOP
_NO_MARGINS: Final = (0.0, 0.0, 0.0, 0.0)  # no hysteresis: no action was unsafe for the track a step ago
_UNSAFE_LANE_CHANGE_LEFT: Final = _CUE["unsafe_lane_change_left"]
_UNSAFE_LANE_CHANGE_RIGHT: Final = _CUE["unsafe_lane_change_right"]
_ESCAPE_LEFT: Final = _CUE["escape_left"]
_ESCAPE_RIGHT: Final = _CUE["escape_right"]
# A lane beside the ego's is known to be there when a vehicle is seen in it within this range along the path.
LANE_EVIDENCE_RANGE_M: Final = 100.0
_VEHICLE_INDICES: Final = frozenset(vocab.CLASSES.index(c) for c in VEHICLE_CLASSES)
_ACTION_NAMES: Final = ("accelerate", "keep", "decelerate", "stop")
_VRU: Final = frozenset(
    {vocab.CLASSES.index(EntityClass.PEDESTRIAN), vocab.CLASSES.index(EntityClass.CYCLIST)}
)

# Path cues. The ego path is the step's ``ego.path`` (a polyline in the ego frame), else the straight line ahead;
# an entity's path coordinates are (s, d): arc length along the path from the ego, signed offset (left > 0).
# - in_path: ahead (s > 0) within the ego corridor, |d| <= lane_half_width.
# - near_path: ahead within one lane width of the path centre, |d| <= 2 * lane_half_width (e.g. at the kerb).
# - conflict: the entity is, or on its current motion will be, in the ego's corridor where the ego is at that
#   moment, were the ego to go on: keeping its speed or speeding up (at PATH_ACCEL), it would be within
#   CONFLICT_BEHIND_M behind to CONFLICT_AHEAD_M ahead of the entity along the path (about a car length and a
#   margin either side of the ego's reference point). The entity moves at its ground velocity (its relative one
#   plus the ego's speed along x). The meeting must be due within the time the ego needs to brake for it,
#   speed / BRAKE_DECEL + BRAKE_LEAD_S, capped at PATH_HORIZON_S: a slow ego may still creep up to a crossing
#   and wait before it. Only for entities ahead of the ego (x > 0).
# - soon: time to collision (range / closing speed) within twice the TTC threshold.
_NEIGHBOUR_REACH_LANES: Final = 2.5
"""Lane widths from the ego's line (its route with ``ego.path``) within which a vehicle may be in a lane beside
the ego's: the reach of the lane-change check, and with a route the bound beyond which a vehicle is judged where
its course takes it (crossing traffic), not by RSS's lateral distance, which is made for cars moving along
neighbouring lanes (CueThresholds.neighbour_reach)."""
PATH_HORIZON_S: Final = 4.0
"""How far ahead in time conflicts are looked for."""
PATH_STEP_S: Final = 0.25
"""Time step of the conflict prediction."""
PATH_ACCEL: Final = 2.5
"""Acceleration (m/s^2) of an ego that speeds up: the far end of where it may be, going on."""
BRAKE_DECEL: Final = 3.0
"""Comfortable braking (m/s^2) that sets when a conflict ahead calls for braking."""
BRAKE_LEAD_S: Final = 2.0
"""Margin (s) on top of the braking time: reaction, the decision period, a safety margin."""
CONFLICT_AHEAD_M: Final = 6.0
"""How far ahead of the ego's reference point an entity in its corridor counts as meeting it."""
CONFLICT_BEHIND_M: Final = 6.0
"""How far behind the ego's reference point (its body, and a margin) an entity in its corridor still meets it."""
_TIMES: Final = np.arange(0.0, PATH_HORIZON_S + 1e-9, PATH_STEP_S)


class Observed:
    """One entity (a track) as seen at one step: what the logic needs of it later, in compact form.

    A value: never changed once built (compared and hashed by its fields). A plain class rather than a frozen
    dataclass because every entity of every step builds one (two with physics cues): mypyc compiles an
    ``__init__`` written out to native code, while a dataclass's generated one stays interpreted and a frozen
    one sets each field through ``object.__setattr__``."""

    __slots__ = ("track", "region", "cls", "cues", "x", "y", "ttc", "box")

    def __init__(
        self,
        track: str,
        region: int,  # index into vocabulary.REGIONS
        cls: int,  # index into vocabulary.CLASSES
        cues: int,  # bits of vocabulary.CUES
        x: float | None = None,
        y: float | None = None,
        ttc: float | None = None,
        box: tuple[float, float, float, float] | None = None,
    ) -> None:
        self.track = track
        self.region = region
        self.cls = cls
        self.cues = cues
        self.x = x
        self.y = y
        self.ttc = ttc
        self.box = box

    @property
    def signature(self) -> tuple[int, int, int]:
        return (self.region, self.cls, self.cues)

    def _key(
        self,
    ) -> tuple[
        str, int, int, int, float | None, float | None, float | None, tuple[float, float, float, float] | None
    ]:
        return (self.track, self.region, self.cls, self.cues, self.x, self.y, self.ttc, self.box)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Observed) and self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    def __repr__(self) -> str:
        return (
            f"Observed(track={self.track!r}, region={self.region!r}, cls={self.cls!r}, cues={self.cues!r}, "
            f"x={self.x!r}, y={self.y!r}, ttc={self.ttc!r}, box={self.box!r})"
        )


@dataclass(frozen=True, slots=True)
class CueThresholds:
    lane_half_width: float
    front_offset: float
    alongside_rear: float
    near: float
    motion: float
    lateral: float
    static: float
    ttc: float
    ego_stopped: float
    ego_fast: float
    lane_following_tan: float  # tangent of lane_following_max_angle_deg
    # Per class (vocabulary.CLASSES order): how far from the ego's path an entity's reference point may be and
    # still meet the ego (a conflict). The lane's half width, or where the two bodies would touch if that is
    # wider: a car 1.9 m off a 3.5 m lane's centre line is not beside a 2 m wide ego, it hits it.
    conflict_half_width: tuple[float, ...]
    neighbour_reach: float  # _NEIGHBOUR_REACH_LANES lane widths (m)

    @staticmethod
    def from_settings(s: LogicSettings) -> CueThresholds:
        nearest = s.rss_position_reference == "nearest_point"  # positions mark edges: no body to add
        reach = tuple(
            max(
                s.lane_half_width_m,
                s.ego_width_m / 2.0 + (0.0 if nearest else _BODIES.get(c, _POINT).half_width),
            )
            for c in vocab.CLASSES
        )
        return CueThresholds(
            s.lane_half_width_m,
            s.front_offset_m,
            s.alongside_rear_m,
            s.near_distance_m,
            s.motion_threshold_mps,
            s.lateral_threshold_mps,
            s.static_threshold_mps,
            s.ttc_threshold_s,
            s.ego_stopped_mps,
            s.ego_fast_mps,
            math.tan(math.radians(s.lane_following_max_angle_deg)),
            reach,
            _NEIGHBOUR_REACH_LANES * (2.0 * s.lane_half_width_m),
        )


# Half length and half width (m) of each class, for gaps between bodies (positions are centres by default).
_BODIES: dict[EntityClass, rss.Body] = {
    EntityClass.CAR: rss.Body(2.5, 1.0),
    EntityClass.VEHICLE: rss.Body(2.5, 1.0),
    EntityClass.BUS: rss.Body(6.0, 1.3),
    EntityClass.TRUCK: rss.Body(6.0, 1.3),
    EntityClass.MOTORCYCLE: rss.Body(1.1, 0.5),
    EntityClass.CYCLIST: rss.Body(0.9, 0.4),
    EntityClass.PEDESTRIAN: rss.Body(0.3, 0.3),
}
_POINT = rss.Body(0.3, 0.3)
_KINEMATICS_MEMO: Final = 4096  # ego speeds kept per Physics object


@dataclass(frozen=True, slots=True)
class Physics:
    """What the physics cues need: the RSS parameters and action model, bodies, and the decision's horizon."""

    params: rss.RssParameters
    ego_body: rss.Body
    bodies: tuple[rss.Body, ...]  # per vocabulary.CLASSES index
    release_margin_m: float
    release_margin_s: float
    headway_min_s: float
    horizon_s: float = 0.5
    # The memo of kinematics(): per ego speed, for this object's parameters and horizon (not copied by replace).
    _kinematics: dict[float, rss.EgoKinematics] = field(
        default_factory=dict, init=False, repr=False, compare=False, hash=False
    )

    def kinematics(self, ego_speed: float) -> rss.EgoKinematics:
        """The ego's motion under each action over this horizon (memoised: speeds repeat from step to step; a
        dict on the object rather than an lru_cache keyed by the parameters, whose hash is worked out in Python
        every call)."""
        kin = self._kinematics.get(ego_speed)
        if kin is None:
            if len(self._kinematics) >= _KINEMATICS_MEMO:
                self._kinematics.clear()
            kin = self._kinematics[ego_speed] = rss.ego_kinematics(ego_speed, self.horizon_s, self.params)
        return kin

    @staticmethod
    def from_settings(s: LogicSettings) -> Physics:
        params = rss.RssParameters(
            response_time_s=s.rss_response_time_s,
            accel_max=s.rss_accel_max_mps2,
            brake_min=s.rss_brake_min_mps2,
            brake_max=s.rss_brake_max_mps2,
            brake_min_correct=s.rss_brake_min_correct_mps2,
            lat_accel_max=s.rss_lat_accel_max_mps2,
            lat_brake_min=s.rss_lat_brake_min_mps2,
            lat_margin_m=s.rss_lat_margin_m,
            min_gap_m=s.rss_min_gap_m,
            accelerate=s.action_accelerate_mps2,
            keep=s.action_keep_mps2,
            decelerate=s.action_decelerate_mps2,
            stop=s.action_stop_mps2,
            lane_change_mps=s.action_lane_change_mps,
            accelerate_hold_s=s.action_accelerate_hold_s,
            lane_following_tan=math.tan(math.radians(s.lane_following_max_angle_deg)),
        )
        nearest = s.rss_position_reference == "nearest_point"
        ego = rss.Body(0.0 if nearest else s.ego_length_m / 2.0, s.ego_width_m / 2.0)
        # Nearest points already mark the entity's edge: nothing of its body is left to subtract.
        bodies = tuple(rss.Body(0.0, 0.0) if nearest else _BODIES.get(c, _POINT) for c in vocab.CLASSES)
        return Physics(
            params,
            ego,
            bodies,
            s.rss_release_margin_m,
            s.rss_release_margin_s,
            s.headway_min_s,
            s.default_horizon_s,
        )


def region_of(x: float, y: float, t: CueThresholds) -> Region:
    """The region of a point in the ego frame (x forward, y left)."""
    if x > t.front_offset:
        if y > t.lane_half_width:
            return Region.FRONT_LEFT
        if y < -t.lane_half_width:
            return Region.FRONT_RIGHT
        return Region.FRONT_CENTER
    if x >= -t.alongside_rear:
        if y > t.lane_half_width:
            return Region.LEFT
        if y < -t.lane_half_width:
            return Region.RIGHT
        return Region.FRONT_CENTER if x >= 0.0 else Region.REAR
    return Region.REAR


def observe(
    entity: Entity,
    track: str,
    ego: EgoState,
    t: CueThresholds,
    velocity: tuple[float, float] | None = None,
    static_mps: float | None = None,
) -> Observed:
    """Ground one entity: its region, class and cue bits. ``velocity`` overrides the entity's own if given;
    ``static_mps`` the ground speed under which it counts as standing (default: the static threshold; the
    engine raises it for a track that was standing a step ago, see ``static_release_mps``).

    Regions and the lateral cues (crossing, cutting in, adjacent) are taken relative to the ego's path (its
    ``ego.path`` when given, else straight ahead); approaching / away / TTC / near are plain ranges. The
    physics cues are added for all entities of a step at once by :func:`with_physics`."""
    return observe_with_motion(entity, track, ego, t, velocity, static_mps)[0]


def observe_with_motion(
    entity: Entity,
    track: str,
    ego: EgoState,
    t: CueThresholds,
    velocity: tuple[float, float] | None = None,
    static_mps: float | None = None,
    motion_static_mps: float | None = None,
) -> tuple[Observed, rss.Relative | None]:
    """:func:`observe`, and with ``motion_static_mps`` given also the entity's motion for the physics cues (else
    None): its place along the ego's path (s ahead, d to the left) and its ground velocity along and across the
    path, with a ground speed below ``motion_static_mps`` taken as standing; known when its position, its motion
    and the ego speed are. One projection onto the path serves both."""
    vel = entity.velocity if entity.velocity is not None else velocity
    cues = _EXISTS if vel is not None else _EXISTS | _UNKNOWN_MOTION
    ttc: float | None = None
    pos = entity.position
    if pos is not None:
        x, y = pos
        path = _path(ego.path) if ego.path is not None else None
        s, d, tx, ty = _frenet(path, x, y)
        region = entity.region if entity.region is not None else region_of(s, d, t)
        dist = math.hypot(x, y)
        if dist <= t.near:
            cues |= _NEAR
        if abs(d) <= 3.0 * t.lane_half_width:
            cues |= _ADJACENT
        if s > 0.0 and abs(d) <= 2.0 * t.lane_half_width:
            cues |= _NEAR_PATH
            if abs(d) <= t.lane_half_width:
                cues |= _IN_PATH
        motion: rss.Relative | None = None
        if vel is not None:
            vx, vy = vel
            if motion_static_mps is not None and ego.speed is not None:
                # Standing for the physics on its own threshold (the squared ground speed, no hypot).
                mx, my = vx + ego.speed, vy
                if mx * mx + my * my < motion_static_mps * motion_static_mps:
                    motion = rss.Relative(s, d, 0.0, 0.0)
                else:
                    motion = rss.Relative(s, d, mx * tx + my * ty, -ty * mx + tx * my)
            range_rate = (x * vx + y * vy) / dist if dist > 1e-6 else -math.hypot(vx, vy)
            if range_rate < -t.motion:
                cues |= _APPROACHING
                ttc = dist / -range_rate
                if ttc < t.ttc:
                    cues |= _CLOSING_FAST
                if ttc <= 2.0 * t.ttc:
                    cues |= _SOON
            elif range_rate > t.motion:
                cues |= _AWAY
            # Lateral motion across the path: the entity's own (ground) velocity, normal to the path there.
            gx, gy = (vx + ego.speed, vy) if ego.speed is not None else (vx, vy)
            if ego.speed is not None and math.hypot(gx, gy) < (
                t.static if static_mps is None else static_mps
            ):
                # Standing: motion below the static threshold is not motion (a parked car or a waiting
                # pedestrian whose velocity estimate jitters is not predicted to drive or walk anywhere).
                cues |= _STATIC
                gx = gy = 0.0
            vd = -ty * gx + tx * gy if path is not None else gy
            if vd < -t.lateral and d > -t.lane_half_width:
                cues |= _L2R
            elif vd > t.lateral and d < t.lane_half_width:
                cues |= _R2L
            if (d > t.lane_half_width and vd < -t.lateral) or (d < -t.lane_half_width and vd > t.lateral):
                cues |= _CUTTING_IN
            # A vehicle moving along the path (merging, cutting in, changing lanes) is judged by the RSS
            # distances with its lateral motion (see with_physics); its course crossing the corridor is a
            # conflict only when it moves at more than the lane-following angle to the path (crossing traffic).
            along = tx * gx + ty * gy
            # Farther from the route than a neighbouring lane, a vehicle is not following a lane beside the ego
            # whatever its angle to the path there (a car across a roundabout's island, on the ring's far side).
            crossing = (
                entity.cls not in VEHICLE_CLASSES
                or abs(vd) > t.lane_following_tan * abs(along)
                or (path is not None and abs(d) > t.neighbour_reach)
            )
            if (
                x > 0.0
                and crossing
                and _conflict(
                    x,
                    y,
                    gx,
                    gy,
                    ego.speed or 0.0,
                    path,
                    t.conflict_half_width[_CLASS_INDEX[entity.cls]],
                    (s, d, along, vd),
                )
            ):
                cues |= _CONFLICT
        elif x > 0.0 and ego.speed is not None and (cues & _IN_PATH):
            # No motion known: treat it as standing still on the path.
            reach = t.conflict_half_width[_CLASS_INDEX[entity.cls]]
            if _conflict(x, y, 0.0, 0.0, ego.speed, path, reach, (s, d, 0.0, 0.0)):
                cues |= _CONFLICT
        observed = Observed(
            track, _REGION_INDEX[region], _CLASS_INDEX[entity.cls], cues, x, y, ttc, entity.box
        )
        return observed, motion
    region = entity.region if entity.region is not None else Region.FRONT_CENTER
    return Observed(track, _REGION_INDEX[region], _CLASS_INDEX[entity.cls], cues, box=entity.box), None


def _frenet(path: _Path | None, x: float, y: float) -> tuple[float, float, float, float]:
    """(s, d, tangent) of an ego-frame point on the ego's path (straight ahead without one)."""
    if path is None:
        return x, y, 1.0, 0.0
    s, d, tx, ty = path.frenet(x, y)
    if s < 0.0:  # behind the ego: the path starts at the ego, so its own frame is the right one
        return x, y, 1.0, 0.0
    return s, d, tx, ty


@dataclass(frozen=True, slots=True)
class PhysicsExplainer:
    """The numbers behind a step's physics cues (gap, RSS minimum, horizon), put into words only when a
    violation is explained: 'because' names them, the hot path does not pay for the text."""

    horizon_s: float
    response_time_s: float
    verdicts: dict[
        str, tuple[rss.LongitudinalVerdict | None, tuple[float, float] | None, tuple[float, float] | None]
    ]

    def detail(self, track: str) -> str | None:
        entry = self.verdicts.get(track)
        if entry is None:
            return None
        lead, left, right = entry
        h = self.horizon_s
        parts: list[str] = []
        if lead is not None:
            text = f"gap {lead.gap_m:.1f} m, RSS minimum {lead.minimum_now_m:.1f} m"
            worst = [
                f"{_ACTION_NAMES[i]} for {h:.2f} s: {g:.1f} m < {need:.1f} m"
                for i, (bad, (g, need)) in enumerate(zip(lead.unsafe, lead.worst, strict=True))
                if bad and math.isfinite(g)
            ]
            parts.append(text + (" (" + "; ".join(worst) + ")" if worst else ""))
        for hit, where in ((left, "left"), (right, "right")):
            if hit is not None:
                parts.append(
                    f"lane change {where} within {h + self.response_time_s:.2f} s: gap {hit[0]:.1f} m < RSS "
                    f"minimum {hit[1]:.1f} m"
                )
        return "; ".join(parts) if parts else None


def with_physics(
    observed: list[Observed],
    motions: list[rss.Relative | None],
    previous_cues: list[int],
    ego_speed: float | None,
    physics: Physics,
    t: CueThresholds,
    committed: bool = False,
    route: bool = False,
) -> tuple[list[Observed], PhysicsExplainer | None]:
    """The step's entities with their physics cues: RSS-unsafe now, each longitudinal action unsafe over the
    horizon, lane changes towards them unsafe, short headway; and what explains them. A predicted conflict (a
    VRU, or a vehicle crossing the path) also counts as an obstacle on the path at its place along it, moving
    at its speed along the path.
    ``previous_cues`` (the tracks' cues at the previous step) set the hysteresis. ``committed``: the ego is
    moving inside a junction, where it clears the conflict zone rather than brake in it, so predicted conflict
    points do not count (what is in its corridor still does). ``route``: the step carries the ego's route
    (``ego.path``); a vehicle farther from it than ``t.neighbour_reach`` is judged as crossing traffic."""
    if ego_speed is None or not any(m is not None for m in motions):
        return observed, None
    p = physics.params
    kin = physics.kinematics(ego_speed)
    ego_body = physics.ego_body
    bodies = physics.bodies
    headway_min = physics.headway_min_s
    release = physics.release_margin_m + physics.release_margin_s * ego_speed
    lane_width = 2.0 * t.lane_half_width
    # Per-step constants of the lane-change test below (the same values as written out per entity).
    own_lane_edge, lane_change_reach = 0.5 * lane_width, t.neighbour_reach
    route_reach = t.neighbour_reach if route else math.inf
    out = list(observed)
    verdicts: dict[
        str, tuple[rss.LongitudinalVerdict | None, tuple[float, float] | None, tuple[float, float] | None]
    ] = {}
    lanes: tuple[int, ...] | None = None  # worked out on first need (only where keeping on is unsafe)
    for i, m in enumerate(motions):
        if m is None:
            continue
        o = observed[i]
        body = bodies[o.cls]
        prev = previous_cues[i]
        margins = (
            (
                (release if prev & _UNSAFE_ACCELERATE else 0.0),
                (release if prev & _UNSAFE_KEEP else 0.0),
                (release if prev & _UNSAFE_DECELERATE else 0.0),
                (release if prev & _UNSAFE_STOP else 0.0),
            )
            if prev & _ANY_UNSAFE_ACTION
            else _NO_MARGINS
        )
        bits = 0
        lead = (
            rss.longitudinal_check(kin, m, body, ego_body, p, margins, False, abs(m.d) > route_reach)
            if m.s > 0.0
            else None
        )
        own_motion = True  # the verdict rests on the entity's own motion, not on a predicted conflict point
        if not committed and o.cues & _CONFLICT and (o.cls in _VRU or not o.cues & _IN_PATH):
            # On its predicted course it will be in the ego's corridor: judged there, with its speed along it.
            on_path = rss.Relative(m.s, 0.0, max(m.vs, 0.0), 0.0)
            point = rss.longitudinal_check(kin, on_path, body, ego_body, p, margins, True)
            if point is not None:
                own_motion = False
                if lead is None or point.gap_m - point.minimum_now_m < lead.gap_m - lead.minimum_now_m:
                    lead = _merge(point, lead)
                else:
                    lead = _merge(lead, point)
        if lead is not None:
            if lead.unsafe_now:
                bits |= _RSS_UNSAFE
            accelerate, keep, decelerate, stop = lead.unsafe
            if accelerate:
                bits |= _UNSAFE_ACCELERATE
            if keep:
                bits |= _UNSAFE_KEEP
                if own_motion:
                    # Keeping straight on is unsafe for this entity on its own motion: is a lane change a way
                    # out?
                    if lanes is None:
                        lanes = _lanes_seen(observed, motions, lane_width)
                    for way in lanes:
                        if rss.lane_change_escape(kin, m, body, ego_body, way, lane_width, p):
                            bits |= _ESCAPE_LEFT if way > 0 else _ESCAPE_RIGHT
            if decelerate:
                bits |= _UNSAFE_DECELERATE
            if stop:
                bits |= _UNSAFE_STOP
            if rss.time_headway(lead.gap_m, ego_speed) < headway_min and abs(m.d) < lane_width:
                bits |= _SHORT_HEADWAY
        d = m.d
        side = 1 if d > 0.0 else -1
        hit = (
            rss.lane_change_unsafe(kin, m, body, ego_body, side, lane_width, p)
            if d * side >= own_lane_edge - body.half_width and abs(d) < lane_change_reach
            else None
        )
        if hit is not None:
            bits |= _UNSAFE_LANE_CHANGE_LEFT if side > 0 else _UNSAFE_LANE_CHANGE_RIGHT
        if bits and rss.clearing(kin, m, body, ego_body):
            bits |= _CLEARING
        if bits:
            out[i] = Observed(o.track, o.region, o.cls, o.cues | bits, o.x, o.y, o.ttc, o.box)
            verdicts[o.track] = (lead, hit if side > 0 else None, hit if side < 0 else None)
    return out, PhysicsExplainer(kin.horizon_s, p.response_time_s, verdicts)


def _lanes_seen(
    observed: list[Observed], motions: list[rss.Relative | None], lane_width: float
) -> tuple[int, ...]:
    """The sides (+1 left, -1 right) where a lane beside the ego's is known: a vehicle is seen in it (its centre
    within the neighbouring lane's band, up to LANE_EVIDENCE_RANGE_M along the path). Without a map this is the
    evidence there is; a lane change is never credited as a way out towards a side where no lane is seen."""
    sides: set[int] = set()
    for o, m in zip(observed, motions, strict=True):
        if m is None or o.cls not in _VEHICLE_INDICES or abs(m.s) > LANE_EVIDENCE_RANGE_M:
            continue
        if 0.5 * lane_width < abs(m.d) <= 1.5 * lane_width:
            sides.add(1 if m.d > 0.0 else -1)
    return tuple(sorted(sides, reverse=True))


def _merge(a: rss.LongitudinalVerdict, b: rss.LongitudinalVerdict | None) -> rss.LongitudinalVerdict:
    """Two verdicts on one entity (its own motion, its conflict point) as one: unsafe where either is; the
    numbers are those of ``a``, the more critical."""
    if b is None:
        return a
    return rss.LongitudinalVerdict(
        a.gap_m,
        a.minimum_now_m,
        a.unsafe_now or b.unsafe_now,
        (
            a.unsafe[0] or b.unsafe[0],
            a.unsafe[1] or b.unsafe[1],
            a.unsafe[2] or b.unsafe[2],
            a.unsafe[3] or b.unsafe[3],
        ),
        a.worst,
        a.horizon_s,
    )


class _Path:
    """A polyline path in the ego frame, for projections to path coordinates (s, d). Beyond its ends the
    first and last segments extend in a straight line."""

    __slots__ = ("a", "u", "length", "start", "offset")

    def __init__(self, points: tuple[tuple[float, float], ...]) -> None:
        pts = np.asarray(points, dtype=np.float64)
        seg = np.diff(pts, axis=0)
        lengths = np.hypot(seg[:, 0], seg[:, 1])
        keep = lengths > 1e-6
        if not keep.any():
            raise ValueError("degenerate path")
        self.a = pts[:-1][keep]
        self.length = lengths[keep]
        self.u = seg[keep] / self.length[:, None]
        self.start = np.concatenate(([0.0], np.cumsum(self.length)[:-1]))
        self.offset = 0.0
        self.offset = float(self._project(np.zeros((1, 2)))[0][0])  # arc length of the ego itself

    def _project(
        self, q: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.intp]]:
        rel = q[:, None, :] - self.a[None, :, :]
        along = rel[..., 0] * self.u[None, :, 0] + rel[..., 1] * self.u[None, :, 1]
        lo = np.zeros_like(self.length)
        hi = self.length.copy()
        lo[0], hi[-1] = -np.inf, np.inf
        clamped = np.clip(along, lo[None, :], hi[None, :])
        cross = self.u[None, :, 0] * rel[..., 1] - self.u[None, :, 1] * rel[..., 0]
        dist2 = (along - clamped) ** 2 + cross**2
        k = np.argmin(dist2, axis=1)
        rows = np.arange(q.shape[0])
        s = self.start[k] + clamped[rows, k] - self.offset
        return s, cross[rows, k], k

    def frenet(self, x: float, y: float) -> tuple[float, float, float, float]:
        """(s, d, tangent x, tangent y) of one point."""
        s, d, k = self._project(np.array([[x, y]]))
        i = int(k[0])
        return float(s[0]), float(d[0]), float(self.u[i, 0]), float(self.u[i, 1])

    def frenet_many(
        self, q: npt.NDArray[np.float64]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        s, d, _ = self._project(q)
        return s, d


@lru_cache(maxsize=256)
def _path(points: tuple[tuple[float, float], ...]) -> _Path | None:
    try:
        return _Path(points)
    except ValueError:
        return None


def path_coordinates(ego: EgoState, x: float, y: float) -> tuple[float, float]:
    """(s, d) of an ego-frame point relative to the ego's path (straight ahead when the step has none)."""
    path = _path(ego.path) if ego.path is not None else None
    if path is None:
        return x, y
    s, d, _, _ = path.frenet(x, y)
    return s, d


def _when(c0: float, c1: float, lo: float, hi: float, t0: float, t1: float) -> tuple[float, float]:
    """The times in [t0, t1] where lo <= c0 + c1 * t <= hi (an empty range has start > end)."""
    if abs(c1) < 1e-9:
        return (t0, t1) if lo <= c0 <= hi else (1.0, 0.0)
    a, b = (lo - c0) / c1, (hi - c0) / c1
    if a > b:
        a, b = b, a
    return max(t0, a), min(t1, b)


def _conflict(
    x: float,
    y: float,
    gx: float,
    gy: float,
    ego_speed: float,
    path: _Path | None,
    half_width: float,
    on_path: tuple[float, float, float, float],
) -> bool:
    """Whether an entity at (x, y) moving at ground velocity (gx, gy) meets the ego in its corridor within the
    time that calls for braking, the ego going on along its path at its speed or faster (see the cues above).
    ``on_path``: the entity's path coordinates and its velocity along and across the path there (s, d, vs, vd),
    as observe has them."""
    v = ego_speed
    due = min(v / BRAKE_DECEL + BRAKE_LEAD_S, PATH_HORIZON_S)  # meetings later than this can wait
    reach = v * due + 0.5 * PATH_ACCEL * due * due + CONFLICT_AHEAD_M
    if math.hypot(x, y) > reach + math.hypot(gx, gy) * due + 2.0 * half_width:
        return False  # cannot meet the ego in time
    if path is None:
        # Straight ahead: corridor and "not yet passed" are linear in time, "reached" is quadratic; exact.
        lo, hi = _when(y, gy, -half_width, half_width, 0.0, due)
        lo, hi = _when(x, gx - v, -CONFLICT_BEHIND_M, math.inf, lo, hi)
        if lo > hi:
            return False
        # Reached by a speeding-up ego: x + (gx - v) t - a t^2 / 2 <= AHEAD, which fails only between the roots.
        a, b, c = 0.5 * PATH_ACCEL, v - gx, CONFLICT_AHEAD_M - x
        disc = b * b - 4.0 * a * c
        if disc <= 0.0:
            return True
        r1, r2 = (-b - math.sqrt(disc)) / (2.0 * a), (-b + math.sqrt(disc)) / (2.0 * a)
        return not (r1 < lo and hi < r2)
    times = _TIMES[_TIMES <= due]
    s, d = path.frenet_many(np.stack((x + gx * times, y + gy * times), axis=1))
    if _meets(s, d, times, v, half_width):
        return True
    # Along the road the path shows: the entity keeps its motion relative to the path (a car on a ring or a
    # curve turns with it, which a straight line misses; it may also go straight on: both are checked).
    s0, d0, vs, vd = on_path
    return _meets(s0 + vs * times, d0 + vd * times, times, v, half_width)


def _meets(
    s: npt.NDArray[np.float64],
    d: npt.NDArray[np.float64],
    times: npt.NDArray[np.float64],
    v: float,
    half_width: float,
) -> bool:
    """Whether an entity at path coordinates (s, d) at ``times`` is in the ego's corridor where the ego, going
    on at ``v`` or speeding up, would be. A sample step can jump over the corridor (a car crossing it at 16 m/s
    is inside for 0.2 s): a side change of d between two samples counts as inside at both."""
    inside = np.abs(d) <= half_width
    jumped = d[:-1] * d[1:] < 0.0
    inside[:-1] |= jumped
    inside[1:] |= jumped
    near = s - v * times
    far = near - 0.5 * PATH_ACCEL * times * times
    return bool((inside & (near >= -CONFLICT_BEHIND_M) & (far <= CONFLICT_AHEAD_M)).any())


def with_cue(observed: Observed, cue: str) -> Observed:
    """The same observation with one more cue (e.g. approaching from box growth in image space)."""
    return Observed(
        observed.track,
        observed.region,
        observed.cls,
        observed.cues | _CUE[cue],
        observed.x,
        observed.y,
        observed.ttc,
        observed.box,
    )


def environment_bits(env: Environment, ego: EgoState, t: CueThresholds) -> int:
    """Bits of the environment and ego predicates that hold at this step."""
    bits = vocab.LIGHT_BITS[env.traffic_light]
    for sign in env.signs:
        bits |= vocab.SIGN_BITS[sign]
    if ego.speed is not None:
        if ego.speed < t.ego_stopped:
            bits |= vocab.ENV_BIT["ego_stopped"]
        else:
            bits |= vocab.ENV_BIT["ego_moving"]
        if ego.speed > t.ego_fast:
            bits |= vocab.ENV_BIT["ego_fast"]
    if ego.in_junction:
        bits |= vocab.ENV_BIT["ego_in_junction"]
    return bits


def finite_difference_velocity(
    previous: Mapping[str, Observed], track: str, position: tuple[float, float], dt: float
) -> tuple[float, float] | None:
    """Relative velocity of a track from its previous position, when both positions and dt are known."""
    prev = previous.get(track)
    if prev is None or prev.x is None or prev.y is None or dt <= 1e-6:
        return None
    return ((position[0] - prev.x) / dt, (position[1] - prev.y) / dt)
