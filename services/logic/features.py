"""Grounding of the environment and target predicates of one step: entities -> signatures, scene -> bits."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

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
    """Ground one entity: its region, class and cue bits. ``velocity`` overrides the entity's own if given."""
    vel = entity.velocity if entity.velocity is not None else velocity
    cues = _EXISTS
    ttc: float | None = None
    pos = entity.position
    if pos is not None:
        x, y = pos
        region = entity.region if entity.region is not None else region_of(x, y, t)
        dist = math.hypot(x, y)
        if dist <= t.near:
            cues |= _NEAR
        if abs(y) <= 3.0 * t.lane_half_width:
            cues |= _ADJACENT
        if vel is not None:
            vx, vy = vel
            range_rate = (x * vx + y * vy) / dist if dist > 1e-6 else -math.hypot(vx, vy)
            if range_rate < -t.motion:
                cues |= _APPROACHING
                ttc = dist / -range_rate
                if ttc < t.ttc:
                    cues |= _CLOSING_FAST
            elif range_rate > t.motion:
                cues |= _AWAY
            if vy < -t.lateral and y > -t.lane_half_width:
                cues |= _L2R
            elif vy > t.lateral and y < t.lane_half_width:
                cues |= _R2L
            if (y > t.lane_half_width and vy < -t.lateral) or (y < -t.lane_half_width and vy > t.lateral):
                cues |= _CUTTING_IN
            if ego.speed is not None and math.hypot(vx + ego.speed, vy) < t.static:
                cues |= _STATIC
        return Observed(track, _REGION_INDEX[region], _CLASS_INDEX[entity.cls], cues, x, y, ttc, entity.box)
    region = entity.region if entity.region is not None else Region.FRONT_CENTER
    return Observed(track, _REGION_INDEX[region], _CLASS_INDEX[entity.cls], cues, box=entity.box)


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
    return bits


def finite_difference_velocity(
    previous: Mapping[str, Observed], track: str, position: tuple[float, float], dt: float
) -> tuple[float, float] | None:
    """Relative velocity of a track from its previous position, when both positions and dt are known."""
    prev = previous.get(track)
    if prev is None or prev.x is None or prev.y is None or dt <= 1e-6:
        return None
    return ((position[0] - prev.x) / dt, (position[1] - prev.y) / dt)
