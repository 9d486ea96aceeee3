"""Grounding of the environment and target predicates of one step: entities -> signatures, scene -> bits."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from services.core.domain import EgoState, Entity, Environment, Region
from services.logic import vocabulary as vocab
from services.logic.settings import LogicSettings

_REGION_INDEX = {r: i for i, r in enumerate(vocab.REGIONS)}
_CLASS_INDEX = {c: i for i, c in enumerate(vocab.CLASSES)}
_CUE = vocab.CUE_BIT
# Module constants: the hot path avoids dict lookups.
_EXISTS, _NEAR, _ADJACENT = _CUE["exists"], _CUE["near"], _CUE["adjacent"]
_APPROACHING, _CLOSING_FAST, _AWAY = _CUE["approaching"], _CUE["closing_fast"], _CUE["away"]
_L2R = _CUE["crossing_left_to_right"] | _CUE["crossing"]
_R2L = _CUE["crossing_right_to_left"] | _CUE["crossing"]
_CUTTING_IN, _STATIC = _CUE["cutting_in"], _CUE["static"]
_IN_PATH, _NEAR_PATH, _CONFLICT, _SOON = _CUE["in_path"], _CUE["near_path"], _CUE["conflict"], _CUE["soon"]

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
PATH_HORIZON_S = 4.0
"""How far ahead in time conflicts are looked for."""
PATH_STEP_S = 0.25
"""Time step of the conflict prediction."""
PATH_ACCEL = 2.5
"""Acceleration (m/s^2) of an ego that speeds up: the far end of where it may be, going on."""
BRAKE_DECEL = 3.0
"""Comfortable braking (m/s^2) that sets when a conflict ahead calls for braking."""
BRAKE_LEAD_S = 2.0
"""Margin (s) on top of the braking time: reaction, the decision period, a safety margin."""
CONFLICT_AHEAD_M = 6.0
"""How far ahead of the ego's reference point an entity in its corridor counts as meeting it."""
CONFLICT_BEHIND_M = 6.0
"""How far behind the ego's reference point (its body, and a margin) an entity in its corridor still meets it."""
_TIMES = np.arange(0.0, PATH_HORIZON_S + 1e-9, PATH_STEP_S)


@dataclass(frozen=True, slots=True)
class Observed:
    """One entity (a track) as seen at one step: what the logic needs of it later, in compact form."""

    track: str
    region: int  # index into vocabulary.REGIONS
    cls: int  # index into vocabulary.CLASSES
    cues: int  # bits of vocabulary.CUES
    x: float | None = None
    y: float | None = None
    ttc: float | None = None
    box: tuple[float, float, float, float] | None = None

    @property
    def signature(self) -> tuple[int, int, int]:
        return (self.region, self.cls, self.cues)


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

    @staticmethod
    def from_settings(s: LogicSettings) -> CueThresholds:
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
) -> Observed:
    """Ground one entity: its region, class and cue bits. ``velocity`` overrides the entity's own if given.

    Regions and the lateral cues (crossing, cutting in, adjacent) are taken relative to the ego's path (its
    ``ego.path`` when given, else straight ahead); approaching / away / TTC / near are plain ranges."""
    vel = entity.velocity if entity.velocity is not None else velocity
    cues = _EXISTS
    ttc: float | None = None
    pos = entity.position
    if pos is not None:
        x, y = pos
        path = _path(ego.path) if ego.path is not None else None
        if path is None:
            s, d, tx, ty = x, y, 1.0, 0.0
        else:
            s, d, tx, ty = path.frenet(x, y)
            if s < 0.0:  # behind the ego: the path starts at the ego, so its own frame is the right one
                s, d, tx, ty = x, y, 1.0, 0.0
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
        if vel is not None:
            vx, vy = vel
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
            vd = -ty * gx + tx * gy if path is not None else vy
            if vd < -t.lateral and d > -t.lane_half_width:
                cues |= _L2R
            elif vd > t.lateral and d < t.lane_half_width:
                cues |= _R2L
            if (d > t.lane_half_width and vd < -t.lateral) or (d < -t.lane_half_width and vd > t.lateral):
                cues |= _CUTTING_IN
            if ego.speed is not None and math.hypot(vx + ego.speed, vy) < t.static:
                cues |= _STATIC
            if x > 0.0 and _conflict(x, y, gx, gy, ego.speed or 0.0, path, t.lane_half_width):
                cues |= _CONFLICT
        elif x > 0.0 and ego.speed is not None and (cues & _IN_PATH):
            # No motion known: treat it as standing still on the path.
            if _conflict(x, y, 0.0, 0.0, ego.speed, path, t.lane_half_width):
                cues |= _CONFLICT
        return Observed(track, _REGION_INDEX[region], _CLASS_INDEX[entity.cls], cues, x, y, ttc, entity.box)
    region = entity.region if entity.region is not None else Region.FRONT_CENTER
    return Observed(track, _REGION_INDEX[region], _CLASS_INDEX[entity.cls], cues, box=entity.box)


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
    x: float, y: float, gx: float, gy: float, ego_speed: float, path: _Path | None, half_width: float
) -> bool:
    """Whether an entity at (x, y) moving at ground velocity (gx, gy) meets the ego in its corridor within the
    time that calls for braking, the ego going on along its path at its speed or faster (see the cues above)."""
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
    near = s - v * times
    far = near - 0.5 * PATH_ACCEL * times * times
    hit = (np.abs(d) <= half_width) & (near >= -CONFLICT_BEHIND_M) & (far <= CONFLICT_AHEAD_M)
    return bool(hit.any())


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
