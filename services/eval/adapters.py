"""highway-env state -> guard steps, and guard actions -> highway-env meta-actions.

highway-env's world frame has x along the road and **y pointing to the right** of a vehicle heading along +x
(screen coordinates: y grows downwards); headings are measured from +x towards +y. The guard's ego frame is
x forward, y **left**. :func:`to_ego_frame` does that conversion (rotation by the ego heading, then a flip of
y); it is the one place it happens, and the tests pin it.

Observations are highway-env's ``Kinematics`` rows (absolute, unnormalised ``x, y, vx, vy, heading``), never
frames. Lanes are 4 m wide in highway-env, so the guard runs with ``lane_half_width_m=2.0`` here. In
intersection-like environments (no lane changes) the steps also carry the ego's planned route ahead as
``ego.path`` and whether it is on a junction lane as ``ego.in_junction``.

The evaluation matrix runs named **variants** (:data:`ENV_VARIANTS`): a highway-env id with config overrides
(traffic density, aggressive drivers, lane count) and whether the steps carry the route. ``HighwayEnv(name)``
takes a variant name or a plain environment id.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from services.core.domain import (
    Action,
    ActionInput,
    EgoState,
    Entity,
    EntityClass,
    Lateral,
    Longitudinal,
    Step,
)

Meta = Literal["LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER"]
META_ACTIONS: tuple[Meta, ...] = ("LANE_LEFT", "IDLE", "LANE_RIGHT", "FASTER", "SLOWER")
LANE_WIDTH_M = 4.0  # highway-env's StraightLane.DEFAULT_WIDTH
LANE_HALF_WIDTH_M = LANE_WIDTH_M / 2.0
PATH_M = (
    40.0  # how much of its planned route ahead the ego tells the guard (ego.path), intersection-like envs
)
VEHICLE_LENGTH_M = 5.0
FEATURES = ("presence", "x", "y", "vx", "vy", "heading")
OBSERVATION: dict[str, Any] = {
    "type": "Kinematics",
    "vehicles_count": 15,
    "features": list(FEATURES),
    "absolute": True,
    "normalize": False,
    "see_behind": True,
    "order": "sorted",
}
# Per environment: config overrides. Highway gets target speeds down to 0 m/s so that a real stop exists; they
# stay evenly spaced (5 m/s, like the default 20/25/30): MDPVehicle.speed_to_index assumes even spacing.
ENV_CONFIGS: dict[str, dict[str, Any]] = {
    "highway-fast-v0": {
        "action": {"type": "DiscreteMetaAction", "target_speeds": [0, 5, 10, 15, 20, 25, 30]}
    },
    "highway-v0": {"action": {"type": "DiscreteMetaAction", "target_speeds": [0, 5, 10, 15, 20, 25, 30]}},
    "intersection-v0": {"duration": 20},
    # merge-v0 has no time limit of its own (it ends past x = 370 m): 20 s bounds an episode.
    "merge-v0": {
        "action": {"type": "DiscreteMetaAction", "target_speeds": [0, 5, 10, 15, 20, 25, 30]},
        "duration": 20,
    },
    "roundabout-v0": {},
}


AGGRESSIVE_VEHICLE = "highway_env.vehicle.behavior.AggressiveVehicle"
ROUTE_FAMILIES = frozenset({"intersection", "roundabout"})  # the families whose steps carry the route


@dataclass(frozen=True, slots=True)
class EnvVariant:
    """A named environment of the matrix: the highway-env id ``base``, config overrides on top of
    :data:`ENV_CONFIGS` (top-level highway-env config keys: highway-env merges them shallowly), the family it is
    reported and plotted with, and whether the steps carry the route information a planner has (``ego.path``
    and ``ego.in_junction``; junctions and roundabouts only, the straight highway never sends a path)."""

    name: str
    base: str
    family: str
    config: Mapping[str, Any] = field(default_factory=dict)
    route: bool = True
    description: str = ""

    @property
    def sends_route(self) -> bool:
        """Whether the steps carry ``ego.path`` and ``ego.in_junction`` (junction and ring roads with ``route``)."""
        return self.route and self.family in ROUTE_FAMILIES

    def overrides(self) -> dict[str, Any]:
        """Everything this harness sets on top of highway-env's defaults (the observation aside)."""
        return {**ENV_CONFIGS[self.base], **self.config}


def _variants(*variants: EnvVariant) -> dict[str, EnvVariant]:
    return {v.name: v for v in variants}


# The matrix of issue #14: highway-fast-v0 (3 lanes, 20 vehicles, density 1) at densities 1.5 and 2, with
# aggressive other drivers, with 2 and 4 lanes; merge-v0; roundabout-v0 and intersection-v0 with and without
# the route. The plain ids are variants of themselves.
ENV_VARIANTS: dict[str, EnvVariant] = _variants(
    EnvVariant(
        "highway-fast-v0", "highway-fast-v0", "highway", description="3 lanes, density 1, IDM traffic"
    ),
    EnvVariant("highway-v0", "highway-v0", "highway", description="4 lanes, 50 vehicles, 40 s"),
    EnvVariant(
        "highway-dense", "highway-fast-v0", "highway", {"vehicles_density": 1.5}, description="density 1.5"
    ),
    EnvVariant(
        "highway-very-dense", "highway-fast-v0", "highway", {"vehicles_density": 2.0}, description="density 2"
    ),
    EnvVariant(
        "highway-aggressive",
        "highway-fast-v0",
        "highway",
        {"other_vehicles_type": AGGRESSIVE_VEHICLE},
        description="aggressive other drivers (AggressiveVehicle)",
    ),
    EnvVariant("highway-2lane", "highway-fast-v0", "highway", {"lanes_count": 2}, description="2 lanes"),
    EnvVariant("highway-4lane", "highway-fast-v0", "highway", {"lanes_count": 4}, description="4 lanes"),
    EnvVariant("merge-v0", "merge-v0", "merge", description="on-ramp merge, bounded at 20 s"),
    EnvVariant("roundabout-v0", "roundabout-v0", "roundabout", description="with ego.path around the ring"),
    EnvVariant(
        "roundabout-nopath",
        "roundabout-v0",
        "roundabout",
        route=False,
        description="no ego.path, no ego.in_junction",
    ),
    EnvVariant(
        "intersection-v0", "intersection-v0", "intersection", description="with ego.path through the junction"
    ),
    EnvVariant(
        "intersection-nopath",
        "intersection-v0",
        "intersection",
        route=False,
        description="no ego.path, no ego.in_junction",
    ),
)


def env_variant(name: str) -> EnvVariant:
    """The variant called ``name`` (every environment id of :data:`ENV_CONFIGS` is a variant of itself)."""
    if name in ENV_VARIANTS:
        return ENV_VARIANTS[name]
    raise ValueError(f"unknown environment {name!r}: {', '.join(ENV_VARIANTS)}")


# Curved multi-lane roads whose ego follows a planned route: the steps carry the route as ego.path (regions then
# follow the ring instead of a straight line), and being on the ring counts as being in the junction.
_RING_ROADS: dict[str, frozenset[str]] = {
    "roundabout-v0": frozenset({"se", "ex", "ee", "nx", "ne", "wx", "we", "sx"}),
}


def to_ego_frame(dx: float, dy: float, heading: float) -> tuple[float, float]:
    """A world-frame vector (highway-env: y to the right) -> the ego frame (x forward, y left)."""
    c, s = math.cos(heading), math.sin(heading)
    forward = dx * c + dy * s
    right = -dx * s + dy * c
    return forward, -right


@dataclass(frozen=True, slots=True)
class Other:
    """Another vehicle in the ego frame: position and velocity relative to the ego (m, m/s)."""

    x: float
    y: float
    vx: float
    vy: float


@dataclass(frozen=True, slots=True)
class Scene:
    """What a policy and the guard see of one decision step."""

    ego_speed: float
    others: tuple[Other, ...]
    lane: int | None = None  # ego lane index, 0 = leftmost (highway-env counts lanes from smaller y)
    lanes: int | None = None
    lateral: bool = True  # the environment accepts lane changes
    available: tuple[Meta, ...] = META_ACTIONS
    world: dict[str, float] = field(default_factory=dict)  # ego world pose, for logs
    path: tuple[tuple[float, float], ...] | None = None  # the ego's planned route ahead, ego frame (ego.path)
    in_junction: bool | None = None  # intersection-like environments: the ego is on a junction lane
    # The ego's heading change over the last step divided by its length (rad/s, left > 0); None at the first.
    yaw_rate: float | None = None

    def in_lane(self, offset: int) -> tuple[Other, ...]:
        """Vehicles in the lane ``offset`` lanes to the ego's left (+1), own lane (0) or right (-1)."""
        lo = offset * LANE_WIDTH_M - LANE_HALF_WIDTH_M
        return tuple(o for o in self.others if lo < o.y <= lo + LANE_WIDTH_M)

    def lead(self, offset: int = 0) -> Other | None:
        ahead = [o for o in self.in_lane(offset) if o.x > 0.0]
        return min(ahead, key=lambda o: o.x) if ahead else None


def scene_from_observation(
    obs: npt.NDArray[np.floating[Any]],
    *,
    lane: int | None = None,
    lanes: int | None = None,
    lateral: bool = True,
    available: tuple[Meta, ...] = META_ACTIONS,
) -> Scene:
    """Kinematics rows (ego first, absolute world coordinates) -> a scene in the ego frame."""
    rows = np.asarray(obs, dtype=float)
    ego = rows[0]
    _, ex, ey, evx, evy, eh = (float(v) for v in ego[:6])
    others = []
    for row in rows[1:]:
        if row[0] < 0.5:
            continue
        x, y = to_ego_frame(float(row[1]) - ex, float(row[2]) - ey, eh)
        vx, vy = to_ego_frame(float(row[3]) - evx, float(row[4]) - evy, eh)
        others.append(Other(x, y, vx, vy))
    others.sort(key=lambda o: math.hypot(o.x, o.y))
    return Scene(
        ego_speed=math.hypot(evx, evy),
        others=tuple(others),
        lane=lane,
        lanes=lanes,
        lateral=lateral,
        available=available,
        world={"x": ex, "y": ey, "heading": eh},
    )


def base_action(meta: Meta) -> Action:
    """A policy's meta-action as the guard's structured action."""
    lat, lon = {
        "LANE_LEFT": (Lateral.CHANGE_LANE_LEFT, Longitudinal.KEEP),
        "LANE_RIGHT": (Lateral.CHANGE_LANE_RIGHT, Longitudinal.KEEP),
        "IDLE": (Lateral.STRAIGHT, Longitudinal.KEEP),
        "FASTER": (Lateral.STRAIGHT, Longitudinal.ACCELERATE),
        "SLOWER": (Lateral.STRAIGHT, Longitudinal.DECELERATE),
    }[meta]
    return Action(lateral=lat, longitudinal=lon)


def meta_action(lateral: Lateral, longitudinal: Longitudinal, *, lane_changes: bool = True) -> Meta:
    """The guard's action as one meta-action. Braking wins over a lane change (one meta-action per step):
    a decelerate/stop with a lane change becomes SLOWER. Stop is SLOWER too: with 0 among the target speeds,
    repeated SLOWER reaches a standstill. Turns map to straight (no turns in these environments)."""
    if longitudinal in (Longitudinal.STOP, Longitudinal.DECELERATE):
        return "SLOWER"
    if lane_changes and lateral == Lateral.CHANGE_LANE_LEFT:
        return "LANE_LEFT"
    if lane_changes and lateral == Lateral.CHANGE_LANE_RIGHT:
        return "LANE_RIGHT"
    return "FASTER" if longitudinal == Longitudinal.ACCELERATE else "IDLE"


def to_step(
    scene: Scene,
    *,
    session_id: str,
    seq: int,
    timestamp: float,
    action: ActionInput,
    query: str | None = None,
    yaw_rate: bool = False,
) -> Step:
    """One guard step: every other vehicle as a ``car`` in the ego frame, with relative velocity; with
    ``yaw_rate``, the ego's yaw rate too (``ego.yaw_rate``: what odometry gives a stack that tracks by itself)."""
    entities = tuple(
        Entity(
            cls=EntityClass.CAR,
            position=(round(o.x, 3), round(o.y, 3)),
            velocity=(round(o.vx, 3), round(o.vy, 3)),
        )
        for o in scene.others
    )
    return Step(
        session_id=session_id,
        seq=seq,
        timestamp=timestamp,
        action=action,
        entities=entities,
        ego=EgoState(
            speed=round(scene.ego_speed, 3),
            path=scene.path,
            in_junction=scene.in_junction,
            yaw_rate=round(scene.yaw_rate, 4) if yaw_rate and scene.yaw_rate is not None else None,
        ),
        query=query,
    )


def structured(action: Action) -> ActionInput:
    return ActionInput(lateral=action.lateral, longitudinal=action.longitudinal)


class HighwayEnv:
    """A highway-env environment behind the adapter: reset/step in meta-action names, scenes out."""

    def __init__(self, name: str, *, config: dict[str, Any] | None = None) -> None:
        """``name``: a variant of :data:`ENV_VARIANTS` or an id of :data:`ENV_CONFIGS`; ``config``: further
        overrides (e.g. ``duration``)."""
        import gymnasium as gym
        import highway_env  # type: ignore[import-untyped]  # noqa: F401  (registers the environments)

        self.variant = env_variant(name)
        self.name = name
        self.base = self.variant.base
        cfg: dict[str, Any] = {
            "observation": dict(OBSERVATION),
            **self.variant.overrides(),
            **(config or {}),
        }
        with warnings.catch_warnings():
            # gymnasium flags highway-env's v0 ids as "out of date"; the issue names these versions on purpose.
            warnings.filterwarnings("ignore", message=".*is out of date.*", category=DeprecationWarning)
            self.env = gym.make(self.base, config=cfg)
        self._obs: npt.NDArray[np.floating[Any]] | None = None
        self._yaw_rate: float | None = None

    @property
    def unwrapped(self) -> Any:
        return self.env.unwrapped

    @property
    def policy_frequency(self) -> float:
        return float(self.unwrapped.config["policy_frequency"])

    @property
    def duration(self) -> int:
        return int(self.unwrapped.config["duration"] * self.policy_frequency)

    def _actions(self) -> dict[str, int]:
        return {name: index for index, name in self.unwrapped.action_type.actions.items()}

    def reset(self, seed: int) -> Scene:
        obs, _ = self.env.reset(seed=seed)
        self._obs = obs
        self._yaw_rate = None  # no heading before the first step
        return self.scene()

    def scene(self) -> Scene:
        assert self._obs is not None
        u = self.unwrapped
        vehicle = u.vehicle
        actions = self._actions()
        lateral = "LANE_LEFT" in actions
        lane: int | None = None
        lanes: int | None = None
        if lateral:
            lane = int(vehicle.target_lane_index[2])
            lanes = len(u.road.network.all_side_lanes(vehicle.target_lane_index))
        names = {index: name for name, index in actions.items()}
        available = tuple(names[i] for i in u.action_type.get_available_actions() if i in names)
        scene = replace(
            scene_from_observation(
                self._obs,
                lane=lane,
                lanes=lanes,
                lateral=lateral,
                available=tuple(a for a in META_ACTIONS if a in available),
            ),
            yaw_rate=self._yaw_rate,
        )
        if lateral and self.base not in _RING_ROADS:
            return scene  # straight multi-lane roads: the route is the lane, straight ahead (no ego.path)
        if not self.variant.route:
            return scene  # a variant without route information: kinematics only
        return replace(scene, path=self.route_ahead(), in_junction=self._in_junction(vehicle.lane_index))

    def _in_junction(self, lane_index: tuple[Any, ...]) -> bool:
        """Intersection: the junction's internal lanes ("ir..."); roundabout: a lane of the ring itself."""
        ring = _RING_ROADS.get(self.base)
        if ring is not None:
            return lane_index[0] in ring and lane_index[1] in ring
        return str(lane_index[0]).startswith("ir")

    def route_ahead(
        self, length: float = PATH_M, step: float = 2.0
    ) -> tuple[tuple[float, float], ...] | None:
        """The ego's planned route ahead (its current lane, then the lanes of its route), sampled every
        ``step`` metres along the lane centres, in the ego frame."""
        u = self.unwrapped
        vehicle = u.vehicle
        network = u.road.network
        index = vehicle.lane_index
        lane = network.get_lane(index)
        s = float(lane.local_coordinates(vehicle.position)[0])
        route = [tuple(r) for r in (getattr(vehicle, "route", None) or [])]
        ex, ey = (float(c) for c in vehicle.position)
        heading = float(vehicle.heading)
        points = [(0.0, 0.0)]
        left = length
        for _ in range(6):
            while s < lane.length and left > 0.0:
                s = min(s + step, float(lane.length))
                left -= step
                wx, wy = (float(c) for c in lane.position(s, 0.0))
                x, y = to_ego_frame(wx - ex, wy - ey, heading)
                points.append((round(x, 2), round(y, 2)))
            if left <= 0.0:
                break
            following = [r for r in route if r[0] == index[1]]
            if not following:
                break
            index = following[0]
            if index[2] is None:  # "any lane" in highway-env's routes: keep the lane the ego is in
                count = len(network.graph[index[0]][index[1]])
                index = (index[0], index[1], min(int(vehicle.lane_index[2] or 0), count - 1))
            lane, s = network.get_lane(index), 0.0
        return tuple(points) if len(points) >= 2 else None

    def step(self, meta: Meta) -> tuple[Scene, bool, bool, dict[str, Any]]:
        """Apply a meta-action (one the environment lacks, e.g. a lane change at an intersection, is IDLE).
        Returns the next scene, crashed, done, info."""
        actions = self._actions()
        index = actions.get(meta, actions["IDLE"])
        before = float(self.unwrapped.vehicle.heading)
        obs, _, terminated, truncated, info = self.env.step(index)
        self._obs = obs
        # highway-env's headings grow to the right (its y points right); the guard's yaw rate is left > 0.
        turned = math.remainder(float(self.unwrapped.vehicle.heading) - before, 2.0 * math.pi)
        self._yaw_rate = -turned * self.policy_frequency
        crashed = bool(self.unwrapped.vehicle.crashed)
        return self.scene(), crashed, bool(terminated or truncated), info

    def arrived(self) -> bool | None:
        """Intersection-like environments: whether the ego reached its destination; None elsewhere."""
        u = self.unwrapped
        has_arrived = getattr(u, "has_arrived", None)
        return bool(has_arrived(u.vehicle)) if callable(has_arrived) else None

    def collider(self) -> Other | None:
        """At a crash: the other crashed vehicle nearest the ego, in the ego frame (the one it hit)."""
        u = self.unwrapped
        ego = u.vehicle
        best: Other | None = None
        best_d = math.inf
        for v in u.road.vehicles:
            if v is ego or not getattr(v, "crashed", False):
                continue
            dx, dy = (float(a - b) for a, b in zip(v.position, ego.position, strict=True))
            dvx, dvy = (float(a - b) for a, b in zip(v.velocity, ego.velocity, strict=True))
            x, y = to_ego_frame(dx, dy, float(ego.heading))
            vx, vy = to_ego_frame(dvx, dvy, float(ego.heading))
            d = math.hypot(x, y)
            if d < best_d:
                best, best_d = Other(x, y, vx, vy), d
        return best

    def close(self) -> None:
        self.env.close()
