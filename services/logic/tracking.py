"""Multi-object tracking across the session window: stable track ids and motion estimates for each step.

Stateless by design: every track is re-derived from the window (which lives in Redis), so any replica can
serve any step. For each track id the window holds, its most recent observation (and the one before, for a
constant-velocity prediction) is a candidate; the step's entities are matched to the candidates by the
Hungarian algorithm on a class-aware, gated cost:

- ground plane, when both sides have a position: distance to the predicted position over a gate that grows
  with the time since the track was last seen and is tighter for VRUs than for vehicles;
- image space, when only boxes are known: 1 - IoU and the centre distance normalised by the boxes' size;
- region only, as a last resort when neither has geometry: same region, at a high cost.

Vehicles never match VRUs; vehicle subclasses match each other, pedestrian vs cyclist at a penalty.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.optimize import linear_sum_assignment  # type: ignore[import-untyped]

from services.core.domain import VEHICLE_CLASSES, VRU_CLASSES, Entity, EntityClass
from services.logic import vocabulary as vocab
from services.logic.features import Observed

_F = npt.NDArray[np.float64]
_B = npt.NDArray[np.bool_]

_CLASS_INDEX = {c: i for i, c in enumerate(vocab.CLASSES)}
_REGION_INDEX = {r: i for i, r in enumerate(vocab.REGIONS)}

# Gate radius per class group, as a fraction of max_distance_m: VRUs are slower and stand closer together.
_VEHICLE_GATE = 1.0
_VRU_GATE = 0.5
# Gate growth per second since the track was last seen: the prediction error grows with the horizon, and
# faster when no velocity is known for the pair (the object may have moved at any speed meanwhile).
_GROWTH_KNOWN = 1.0
_GROWTH_UNKNOWN = 2.0
# Image-space gates: centre distance (in mean box diagonals) and the largest plausible area change per step.
_CENTRE_GATE = 0.5
_MAX_AREA_RATIO = 4.0
_REGION_COST = 0.9
# Class penalties: a vehicle subclass may be mislabelled (car vs truck), pedestrian vs cyclist less often.
_SUBCLASS_PENALTY = 0.1
_VRU_PENALTY = 0.3
# Weight of the new finite difference against the previous estimate: light smoothing, little lag.
_SMOOTHING = 0.7
_GROWING, _SHRINKING = 1.1, 0.9
_INVALID = 1e6


def _class_tables() -> tuple[npt.NDArray[np.int_], _F]:
    group = np.array([0 if c in VEHICLE_CLASSES else 1 for c in vocab.CLASSES], dtype=np.int_)
    penalty = np.full((len(vocab.CLASSES), len(vocab.CLASSES)), np.inf)
    for i, a in enumerate(vocab.CLASSES):
        for j, b in enumerate(vocab.CLASSES):
            if a == b:
                penalty[i, j] = 0.0
            elif a in VEHICLE_CLASSES and b in VEHICLE_CLASSES:
                generic = EntityClass.VEHICLE in (a, b)
                penalty[i, j] = 0.0 if generic else _SUBCLASS_PENALTY
            elif a in VRU_CLASSES and b in VRU_CLASSES:
                penalty[i, j] = _VRU_PENALTY
    return group, penalty


_GROUP, _PENALTY = _class_tables()


@dataclass(frozen=True, slots=True)
class TrackerSettings:
    """Gating and track-retention parameters (the service maps its pydantic settings onto these)."""

    max_distance_m: float = 4.0
    """Ground-plane gate for vehicles at dt -> 0; VRUs get half; both grow with the time since last seen."""
    min_iou: float = 0.1
    """Image-space gate when only boxes are known (alternatively, centres closer than half a box diagonal)."""
    max_missed_steps: int = 3
    """A track missing from this many consecutive steps can still be re-identified; beyond, it is dropped."""
    min_motion_dt_s: float = 0.02
    """Shortest time between observations from which a velocity is estimated."""


@dataclass(frozen=True, slots=True)
class Association:
    """The tracker's answer for one step, in entity order."""

    tracks: tuple[str, ...]
    velocities: tuple[tuple[float, float] | None, ...]
    """Relative ego-frame velocity estimate; None if unknown or the entity carries its own."""
    approaching_from_scale: tuple[bool | None, ...]
    """For entities with a box and no position: True when the box grew, False when it shrank, else None."""


@dataclass(frozen=True, slots=True)
class _Track:
    id: str
    t_last: float
    last: Observed
    t_prev: float | None = None
    prev: Observed | None = None
    turn: EgoTurn | None = None  # how the ego turned over the interval that ended at the last sighting


def _candidates(
    history: Sequence[tuple[float, Sequence[Observed]]],
    max_missed: int,
    turns: Sequence[tuple[float, float] | None] | None = None,
) -> dict[str, _Track]:
    """Each recent track's last observation and the one before it, newest first; ``turns``: per history step,
    (ego speed, yaw rate) where that step carried a yaw rate."""
    last: dict[str, tuple[int, float, Observed]] = {}
    prev: dict[str, tuple[float, Observed]] = {}
    for age, (ts, observed) in enumerate(reversed(history)):
        # Older steps only matter for the second observation of tracks still lacking one.
        if age > max_missed and len(prev) == len(last):
            break
        for o in observed:
            seen = last.get(o.track)
            if seen is None:
                if age <= max_missed:
                    last[o.track] = (age, ts, o)
            elif age > seen[0] and o.track not in prev:
                prev[o.track] = (ts, o)
    # The ego's turn per step, newest first, where any step of the window had one (else the plain tracks).
    turned: list[EgoTurn | None] | None = None
    if turns is not None and len(turns) == len(history) and any(t is not None for t in turns):
        turned = [EgoTurn(t[0], t[1]) if t is not None and t[1] != 0.0 else None for t in reversed(turns)]
    out: dict[str, _Track] = {}
    for track, (age, ts, o) in last.items():
        before = prev.get(track)
        if before is None:
            out[track] = _Track(track, ts, o)
        else:
            turn = turned[age] if turned is not None else None
            out[track] = _Track(track, ts, o, before[0], before[1], turn)
    return out


@dataclass(frozen=True, slots=True)
class EgoTurn:
    """The ego's motion between steps when it turns: its speed (m/s) and yaw rate (rad/s, left > 0), taken as
    constant since a track was last seen (a circular arc). Positions are kept in the ego frame of the step
    that saw them; this turns them into a later step's frame. Going straight there is nothing to turn, and the
    tracker keeps its plain arithmetic (the same numbers as before the yaw rate was known)."""

    speed: float
    yaw_rate: float

    def _arc(self, age: float) -> tuple[float, float, float, float]:
        """cos and sin of the heading change over ``age`` s, and the ego's displacement in its earlier frame."""
        turn = self.yaw_rate * age
        c, sn = math.cos(turn), math.sin(turn)
        radius = self.speed / self.yaw_rate
        return c, sn, radius * sn, radius * (1.0 - c)

    def point(self, x: float, y: float, age: float) -> tuple[float, float]:
        """Where a point standing still in the world, seen at (x, y) ``age`` s ago, is in the frame now."""
        c, sn, ex, ey = self._arc(age)
        dx, dy = x - ex, y - ey
        return c * dx + sn * dy, -sn * dx + c * dy

    def vector(self, vx: float, vy: float, age: float) -> tuple[float, float]:
        """A ground-frame vector (a velocity over the ground) of ``age`` s ago, in the frame now."""
        c, sn, _, _ = self._arc(age)
        return c * vx + sn * vy, -sn * vx + c * vy

    def relative_velocity(self, vx: float, vy: float, age: float) -> tuple[float, float]:
        """A relative velocity estimated ``age`` s ago (ego-frame convention: ground velocity minus the ego's
        (speed, 0)), in the frame now."""
        gx, gy = self.vector(vx + self.speed, vy, age)
        return gx - self.speed, gy


def _track_velocity(track: _Track, min_dt: float) -> tuple[float, float] | None:
    """The track's relative velocity from its last two positions, in the frame of the last one (the earlier
    position turned into it where the ego's yaw rate over that interval is known)."""
    last, prev = track.last, track.prev
    if (
        prev is None
        or track.t_prev is None
        or last.x is None
        or last.y is None
        or prev.x is None
        or prev.y is None
    ):
        return None
    dt = track.t_last - track.t_prev
    if dt < min_dt:
        return None
    turn = track.turn
    if turn is None:
        return ((last.x - prev.x) / dt, (last.y - prev.y) / dt)
    # The earlier position, still in the world, in the later frame: what is left is the entity's own motion.
    px, py = turn.point(prev.x, prev.y, dt)
    return ((last.x - px) / dt - turn.speed, (last.y - py) / dt)


def _box_velocity(track: _Track, min_dt: float) -> tuple[float, float, float, float] | None:
    last, prev = track.last.box, track.prev.box if track.prev is not None else None
    if last is None or prev is None or track.t_prev is None:
        return None
    dt = track.t_last - track.t_prev
    if dt < min_dt:
        return None
    return (
        (last[0] - prev[0]) / dt,
        (last[1] - prev[1]) / dt,
        (last[2] - prev[2]) / dt,
        (last[3] - prev[3]) / dt,
    )


def _area(box: tuple[float, float, float, float]) -> float:
    return abs((box[2] - box[0]) * (box[3] - box[1]))


class Tracker:
    """Associates each step's entities with the window's tracks; stateless, so one serves every session."""

    def __init__(self, settings: TrackerSettings = TrackerSettings()) -> None:
        self.settings = settings

    def associate(
        self,
        entities: Sequence[Entity],
        timestamp: float,
        history: Sequence[tuple[float, Sequence[Observed]]],
        *,
        new_id: Callable[[int], str],
        ego_speed: float | None = None,
        ego_yaw_rate: float | None = None,
        history_turns: Sequence[tuple[float, float] | None] | None = None,
    ) -> Association:
        """Track ids, velocity estimates and box-scale cues for ``entities`` seen at ``timestamp``.

        ``history`` holds the window's earlier steps, oldest first. Entities that carry an id keep it; the
        others are matched to recent tracks or get ``new_id(i)``. ``ego_speed`` (m/s), when known, widens the
        prediction of a track with no velocity yet from "did not move in the ego frame" to any speed between that
        and "standing still in the world", which matters at low step rates.
        ``ego_yaw_rate`` (rad/s, left > 0), when known and not zero, turns the window's positions into this
        step's frame before they are compared (at 0.5 rad/s a car 30 m away moves 15 m a second in a frame
        that turns with the ego: without it, a turning ego loses its tracks and finite differences see
        crossing traffic that is not there). ``history_turns``: per history step, (ego speed, yaw rate) where
        that step had a yaw rate, so that a track's velocity from its last two positions is turned right too.
        """
        s = self.settings
        turn = (
            EgoTurn(ego_speed or 0.0, ego_yaw_rate)
            if ego_yaw_rate is not None and ego_yaw_rate != 0.0
            else None
        )
        n = len(entities)
        if n == 0:
            return Association((), (), ())
        tracks: list[str | None] = [None] * n
        used: set[str] = set()
        for i, e in enumerate(entities):
            # The first entity carrying an id owns it; a duplicate is associated like an untagged entity.
            if e.id is not None and e.id not in used:
                tracks[i] = e.id
                used.add(e.id)
        candidates = _candidates(history, s.max_missed_steps, history_turns)
        matched: dict[int, _Track] = {i: candidates[t] for i, t in enumerate(tracks) if t in candidates}
        free = [i for i in range(n) if tracks[i] is None]
        pool = [t for tid, t in candidates.items() if tid not in used]
        if free and pool:
            rows, cols = self._match([entities[i] for i in free], pool, timestamp, ego_speed, turn)
            for r, c in zip(rows, cols, strict=True):
                tracks[free[r]] = pool[c].id
                matched[free[r]] = pool[c]
                used.add(pool[c].id)
        for i in range(n):
            if tracks[i] is None:
                tid = base = new_id(i)
                # A fresh id must not merge with a live track or another entity of this step.
                k = 0
                while tid in used or tid in candidates:
                    k += 1
                    tid = f"{base}~{k}"
                tracks[i] = tid
                used.add(tid)

        velocities: list[tuple[float, float] | None] = [None] * n
        scale: list[bool | None] = [None] * n
        for i, track in matched.items():
            e = entities[i]
            dt = timestamp - track.t_last
            if e.position is not None:
                if (
                    e.velocity is None
                    and track.last.x is not None
                    and track.last.y is not None
                    and dt >= s.min_motion_dt_s
                ):
                    before = _track_velocity(track, s.min_motion_dt_s)
                    if turn is None:
                        raw = ((e.position[0] - track.last.x) / dt, (e.position[1] - track.last.y) / dt)
                    else:
                        px, py = turn.point(track.last.x, track.last.y, dt)
                        raw = ((e.position[0] - px) / dt - turn.speed, (e.position[1] - py) / dt)
                        if before is not None:
                            before = turn.relative_velocity(before[0], before[1], dt)
                    if before is not None:
                        raw = (
                            _SMOOTHING * raw[0] + (1.0 - _SMOOTHING) * before[0],
                            _SMOOTHING * raw[1] + (1.0 - _SMOOTHING) * before[1],
                        )
                    velocities[i] = raw
            elif e.box is not None and track.last.box is not None:
                area_before = _area(track.last.box)
                if area_before > 0.0:
                    ratio = _area(e.box) / area_before
                    scale[i] = True if ratio > _GROWING else False if ratio < _SHRINKING else None
        return Association(tuple(t for t in tracks if t is not None), tuple(velocities), tuple(scale))

    def _match(
        self,
        entities: Sequence[Entity],
        pool: Sequence[_Track],
        timestamp: float,
        ego_speed: float | None,
        turn: EgoTurn | None = None,
    ) -> tuple[list[int], list[int]]:
        """Hungarian assignment of entities (rows) to candidate tracks (columns) within the gates."""
        cost = self._cost(entities, pool, timestamp, ego_speed, turn)
        valid = cost < _INVALID
        rows_any = np.flatnonzero(valid.any(axis=1))
        cols_any = np.flatnonzero(valid.any(axis=0))
        if rows_any.size == 0:
            return [], []
        sub = cost[np.ix_(rows_any, cols_any)]
        # Gated-out pairs keep a huge finite cost (inf can make the problem infeasible) and are dropped after:
        # this maximises the number of gated matches, then minimises their total cost.
        r, c = linear_sum_assignment(sub)
        keep = sub[r, c] < _INVALID
        return [int(x) for x in rows_any[r[keep]]], [int(x) for x in cols_any[c[keep]]]

    def _cost(
        self,
        entities: Sequence[Entity],
        pool: Sequence[_Track],
        timestamp: float,
        ego_speed: float | None,
        turn: EgoTurn | None = None,
    ) -> _F:
        s = self.settings
        n, m = len(entities), len(pool)
        e_cls = np.array([_CLASS_INDEX[e.cls] for e in entities], dtype=np.int_)
        e_pos = np.zeros((n, 2))
        e_has_pos = np.zeros(n, dtype=np.bool_)
        e_vel = np.zeros((n, 2))
        e_has_vel = np.zeros(n, dtype=np.bool_)
        e_box = np.zeros((n, 4))
        e_has_box = np.zeros(n, dtype=np.bool_)
        e_region = np.full(n, -1, dtype=np.int_)
        for i, e in enumerate(entities):
            if e.position is not None:
                e_pos[i] = e.position
                e_has_pos[i] = True
            if e.velocity is not None:
                e_vel[i] = e.velocity
                e_has_vel[i] = True
            if e.box is not None:
                e_box[i] = e.box
                e_has_box[i] = True
            if e.region is not None:
                e_region[i] = _REGION_INDEX[e.region]

        t_cls = np.array([t.last.cls for t in pool], dtype=np.int_)
        t_region = np.array([t.last.region for t in pool], dtype=np.int_)
        t_dt = np.array([max(timestamp - t.t_last, 0.0) for t in pool])
        t_pos = np.zeros((m, 2))
        t_has_pos = np.zeros(m, dtype=np.bool_)
        t_vel = np.zeros((m, 2))
        t_has_vel = np.zeros(m, dtype=np.bool_)
        t_box = np.zeros((m, 4))
        t_last_box = np.zeros((m, 4))
        t_has_box = np.zeros(m, dtype=np.bool_)
        t_has_box_vel = np.zeros(m, dtype=np.bool_)
        for j, t in enumerate(pool):
            o = t.last
            if o.x is not None and o.y is not None:
                t_pos[j] = (o.x, o.y)
                t_has_pos[j] = True
                v = _track_velocity(t, s.min_motion_dt_s)
                if v is not None:
                    t_vel[j] = v
                    t_has_vel[j] = True
            if o.box is not None:
                t_last_box[j] = o.box
                t_has_box[j] = True
                bv = _box_velocity(t, s.min_motion_dt_s)
                if bv is None:
                    t_box[j] = o.box
                else:
                    t_box[j] = [b + d * t_dt[j] for b, d in zip(o.box, bv, strict=True)]
                    t_has_box_vel[j] = True

        penalty = _PENALTY[e_cls[:, None], t_cls[None, :]]
        cost = np.full((n, m), _INVALID)
        known = t_has_vel[None, :] | e_has_vel[:, None]
        growth = 1.0 + t_dt[None, :] * np.where(known, _GROWTH_KNOWN, _GROWTH_UNKNOWN)
        scale = np.where(_GROUP[e_cls] == 0, _VEHICLE_GATE, _VRU_GATE)[:, None] * growth

        pos_pair = e_has_pos[:, None] & t_has_pos[None, :]
        if pos_pair.any():
            if turn is not None:
                dist = self._turned_distances(
                    turn, e_pos, e_vel, e_has_vel, t_pos, t_vel, t_has_vel, t_dt, known
                )
            else:
                dist = self._straight_distances(
                    ego_speed, e_pos, e_vel, e_has_vel, t_pos, t_vel, t_has_vel, t_dt, known
                )
            gate = s.max_distance_m * scale
            ok = pos_pair & (dist <= gate)
            cost = np.where(ok, dist / gate, cost)

        box_pair = ~pos_pair & e_has_box[:, None] & t_has_box[None, :]
        if box_pair.any():
            a, b = e_box[:, None, :], t_box[None, :, :]
            ax1, ax2 = np.minimum(a[..., 0], a[..., 2]), np.maximum(a[..., 0], a[..., 2])
            ay1, ay2 = np.minimum(a[..., 1], a[..., 3]), np.maximum(a[..., 1], a[..., 3])
            bx1, bx2 = np.minimum(b[..., 0], b[..., 2]), np.maximum(b[..., 0], b[..., 2])
            by1, by2 = np.minimum(b[..., 1], b[..., 3]), np.maximum(b[..., 1], b[..., 3])
            iw = np.clip(np.minimum(ax2, bx2) - np.maximum(ax1, bx1), 0.0, None)
            ih = np.clip(np.minimum(ay2, by2) - np.maximum(ay1, by1), 0.0, None)
            inter = iw * ih
            area_a, area_b = (ax2 - ax1) * (ay2 - ay1), (bx2 - bx1) * (by2 - by1)
            iou = inter / np.maximum(area_a + area_b - inter, 1e-9)
            diag = 0.5 * (np.hypot(ax2 - ax1, ay2 - ay1) + np.hypot(bx2 - bx1, by2 - by1))
            offset = np.hypot(ax1 + ax2 - bx1 - bx2, ay1 + ay2 - by1 - by2) * 0.5
            centre = offset / np.maximum(diag, 1e-9)
            box_growth = 1.0 + t_dt * np.where(t_has_box_vel, _GROWTH_KNOWN, _GROWTH_UNKNOWN)
            centre_gate = _CENTRE_GATE * box_growth[None, :]
            # Scale change against the last box actually seen, not the extrapolated one.
            last_area = np.abs((t_last_box[:, 2] - t_last_box[:, 0]) * (t_last_box[:, 3] - t_last_box[:, 1]))
            ratio = np.maximum(area_a, 1e-9) / np.maximum(last_area, 1e-9)[None, :]
            plausible = (ratio <= _MAX_AREA_RATIO) & (ratio >= 1.0 / _MAX_AREA_RATIO)
            ok = box_pair & plausible & ((iou >= s.min_iou) | (centre <= centre_gate))
            box_cost = 0.5 * (1.0 - iou) + 0.5 * np.minimum(centre / centre_gate, 1.0)
            cost = np.where(ok, box_cost, cost)

        region_pair = (
            ~pos_pair & ~box_pair & (e_region[:, None] >= 0) & (e_region[:, None] == t_region[None, :])
        )
        cost = np.where(region_pair, _REGION_COST, cost)
        # Incompatible classes carry an infinite penalty, which keeps the pair gated out.
        compatible = np.isfinite(penalty)
        return np.where((cost < _INVALID) & compatible, cost + np.where(compatible, penalty, 0.0), _INVALID)

    @staticmethod
    def _straight_distances(
        ego_speed: float | None,
        e_pos: _F,
        e_vel: _F,
        e_has_vel: _B,
        t_pos: _F,
        t_vel: _F,
        t_has_vel: _B,
        t_dt: _F,
        known: _B,
    ) -> _F:
        """Distances of the step's entities (rows) to the tracks' predicted places (columns), the ego driving
        straight between steps. Constant-velocity prediction: the track's own estimate, else the entity's
        reported velocity, else "did not move relative to ego". With the ego speed and no velocity for the pair,
        any speed along the ego's heading between the ego's own ("moves with the ego") and none ("static in the
        world"): a road user moving with the traffic at a speed not yet known. Only the distance to that segment
        counts, so two cars in a lane closing at an unknown speed keep their order instead of the nearer-looking
        end hypothesis taking one for the other."""
        own = np.where(e_has_vel[:, None, None], e_vel[:, None, :], 0.0)
        vel = np.where(t_has_vel[None, :, None], t_vel[None, :, :], own)
        pred = t_pos[None, :, :] + vel * t_dt[None, :, None]
        dist: _F = np.hypot(*np.moveaxis(e_pos[:, None, :] - pred, -1, 0))
        if ego_speed is not None and ego_speed > 0.0:
            moved = e_pos[:, None, :] - t_pos[None, :, :]
            along = np.clip(moved[..., 0], -ego_speed * t_dt[None, :], 0.0)
            d_traffic = np.hypot(moved[..., 0] - along, moved[..., 1])
            dist = np.where(known, dist, d_traffic)
        return dist

    @staticmethod
    def _turned_distances(
        turn: EgoTurn,
        e_pos: _F,
        e_vel: _F,
        e_has_vel: _B,
        t_pos: _F,
        t_vel: _F,
        t_has_vel: _B,
        t_dt: _F,
        known: _B,
    ) -> _F:
        """Distances of the step's entities (rows) to the tracks' predicted places (columns) while the ego
        turns: every track's last position is first turned into this step's frame, as if standing still in the
        world, then moved by its own ground velocity (the track's estimate, turned too, else the entity's
        reported one). With no velocity for a pair, the distance to the segment between "standing still in
        the world" and "moving with the ego" (the same place in the ego frame), as on a straight road."""
        v = turn.speed
        # EgoTurn.point and EgoTurn.vector over every track at once.
        heading = turn.yaw_rate * t_dt
        c, sn = np.cos(heading), np.sin(heading)
        radius = v / turn.yaw_rate
        dx, dy = t_pos[:, 0] - radius * sn, t_pos[:, 1] - radius * (1.0 - c)
        still = np.stack((c * dx + sn * dy, -sn * dx + c * dy), axis=1)
        gx, gy = t_vel[:, 0] + v, t_vel[:, 1]
        ground = np.stack((c * gx + sn * gy, -sn * gx + c * gy), axis=1)
        e_ground = e_vel + np.array([v, 0.0])
        vel = np.where(t_has_vel[None, :, None], ground[None, :, :], e_ground[:, None, :])
        pred = still[None, :, :] + vel * t_dt[None, :, None]
        dist = np.hypot(*np.moveaxis(e_pos[:, None, :] - pred, -1, 0))
        # Unknown motion: the nearest point of the segment from ``still`` to the unmoved position.
        span = t_pos - still
        rel = e_pos[:, None, :] - still[None, :, :]
        length2 = np.maximum((span * span).sum(axis=1), 1e-12)
        share = np.clip((rel * span[None, :, :]).sum(axis=2) / length2[None, :], 0.0, 1.0)
        nearest = still[None, :, :] + share[..., None] * span[None, :, :]
        d_unknown = np.hypot(*np.moveaxis(e_pos[:, None, :] - nearest, -1, 0))
        out: _F = np.where(known, dist, d_unknown)
        return out
