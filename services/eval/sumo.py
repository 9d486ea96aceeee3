"""The SUMO tier: a signalised 4-way junction with pedestrian crossings, generated at run time, driven headless
through libsumo (traci as the fallback), the ego controlled per step through the guard.

Frames. SUMO's world frame has x east, y north; vehicle and person angles are **degrees clockwise from north**
(0 = north, 90 = east). A heading θ has the world unit vector (sin θ, cos θ) and its left normal (-cos θ, sin θ).
The guard's ego frame is x forward, y left: :func:`to_ego_frame` is the one place that conversion happens, and
the tests pin it.

Scenario per seed (all timings from ``random.Random(seed)``): the ego enters from the south, goes straight,
left or right; the ego's signal turns yellow then red at a seeded time around its arrival; background cars on
every approach; pedestrians walk over the crossing of the ego's exit arm with seeded departures (in a turn
they walk on their green, in the ego's path). The ego ignores right of way and red lights itself (speed mode
7: safe gap to the leader, physical limits), so whether it stops is up to the policy and the guard.

Steps carry the ego's route ahead as ``ego.path`` (its lane, the junction's internal lanes and its exit lane,
from SUMO's lane shapes, in the ego frame) and ``ego.in_junction``; the guard runs with this tier's 3.6 m lanes.

Events: collisions from ``simulation.getCollisions()`` (``--collision.check-junctions true``, action warn),
red-light violations when the ego leaves its approach lane for the junction while its link shows red, arrival
when the ego reaches the end of its route within the time limit.
"""

from __future__ import annotations

import asyncio
import math
import os
import random
import shutil
import subprocess
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from services.core.domain import (
    ActionInput,
    EgoState,
    Entity,
    EntityClass,
    Environment,
    Lateral,
    Longitudinal,
    Step,
    TrafficLight,
)
from services.eval.guard import Guard, InProcessGuard, Mode, RemoteGuard, mode
from services.eval.metrics import Summary, mcnemar, summarize, wilson
from services.eval.report import markdown
from services.eval.runner import Episode, StepLog

ENV_NAME = "sumo-junction"
ARM_M = 120.0  # junction centre to each outer node
LANE_WIDTH_M = 3.6
SPEED_LIMIT = 13.89  # m/s (50 km/h)
STEP_S = 0.1  # SUMO step
DECISION_EVERY = 5  # SUMO steps per guard decision (0.5 s)
TIME_LIMIT_S = 60.0
SENSOR_RANGE_M = 60.0
PATH_M = 50.0  # how much of its route ahead the ego tells the guard (ego.path)
ACCEL = 2.0  # m/s^2 of "accelerate"
DECEL = 3.5  # m/s^2 of "decelerate"
STOP_DECEL = 7.0  # m/s^2 of "stop"
EGO = "ego"
Turn = Literal["straight", "left", "right"]
Control = Literal["accelerate", "keep", "decelerate", "stop"]
CONTROLS: dict[Longitudinal, Control] = {
    Longitudinal.ACCELERATE: "accelerate",
    Longitudinal.KEEP: "keep",
    Longitudinal.DECELERATE: "decelerate",
    Longitudinal.STOP: "stop",
}
EGO_ROUTES: dict[Turn, tuple[str, str]] = {
    "straight": ("S2C", "C2N"),
    "left": ("S2C", "C2W"),
    "right": ("S2C", "C2E"),
}
# Pedestrian walks over the ego's exit arm: (from edge, to edge) on the two sidewalks of that arm.
EXIT_CROSSINGS: dict[Turn, tuple[tuple[str, str], tuple[str, str]]] = {
    "straight": (("N2C", "C2N"), ("C2N", "N2C")),
    "left": (("W2C", "C2W"), ("C2W", "W2C")),
    "right": (("E2C", "C2E"), ("C2E", "E2C")),
}


# --- frames ---------------------------------------------------------------------------------------------------
def to_ego_frame(dx: float, dy: float, angle_deg: float) -> tuple[float, float]:
    """A world vector (x east, y north) -> the ego frame (x forward, y left) for an ego heading ``angle_deg``
    (SUMO: degrees clockwise from north)."""
    a = math.radians(angle_deg)
    s, c = math.sin(a), math.cos(a)
    return dx * s + dy * c, -dx * c + dy * s


def velocity(speed: float, angle_deg: float) -> tuple[float, float]:
    """World velocity (x east, y north) of something moving at ``speed`` with SUMO heading ``angle_deg``."""
    a = math.radians(angle_deg)
    return speed * math.sin(a), speed * math.cos(a)


def light_of(state: str) -> TrafficLight:
    """A SUMO link state character -> the guard's light."""
    if state in "rRs":
        return TrafficLight.RED
    if state in "yYu":
        return TrafficLight.YELLOW
    if state in "gG":
        return TrafficLight.GREEN
    return TrafficLight.NONE


# --- network --------------------------------------------------------------------------------------------------
def sumo_binary(name: str) -> str:
    """``sumo`` / ``netconvert`` from the eclipse-sumo wheel (its SUMO_HOME), else from PATH."""
    try:
        import sumo  # type: ignore[import-untyped]

        path = Path(sumo.SUMO_HOME) / "bin" / name
        if path.exists():
            return str(path)
    except ImportError:
        pass
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"{name} not found: pip install eclipse-sumo==1.28.0")
    return found


def write_network(folder: Path) -> Path:
    """Nodes and edges XML of the junction, then ``netconvert --sidewalks.guess --crossings.guess
    --walkingareas`` -> ``junction.net.xml``."""
    folder.mkdir(parents=True, exist_ok=True)
    nodes = {"C": (0.0, 0.0), "N": (0.0, ARM_M), "S": (0.0, -ARM_M), "E": (ARM_M, 0.0), "W": (-ARM_M, 0.0)}
    (folder / "junction.nod.xml").write_text(
        "<nodes>\n"
        + "".join(
            f'  <node id="{k}" x="{x}" y="{y}" type="{"traffic_light" if k == "C" else "priority"}"/>\n'
            for k, (x, y) in nodes.items()
        )
        + "</nodes>\n",
        encoding="utf-8",
    )
    edges = []
    for arm in "NSEW":
        for a, b in ((arm, "C"), ("C", arm)):
            edges.append(
                f'  <edge id="{a}2{b}" from="{a}" to="{b}" numLanes="1" speed="{SPEED_LIMIT}" '
                f'width="{LANE_WIDTH_M}"/>\n'
            )
    (folder / "junction.edg.xml").write_text("<edges>\n" + "".join(edges) + "</edges>\n", encoding="utf-8")
    net = folder / "junction.net.xml"
    subprocess.run(
        [
            sumo_binary("netconvert"),
            "--node-files",
            str(folder / "junction.nod.xml"),
            "--edge-files",
            str(folder / "junction.edg.xml"),
            "--sidewalks.guess",
            "--crossings.guess",
            "--walkingareas",
            "--no-turnarounds",
            "--tls.default-type",
            "static",
            "--tls.green.time",
            "15",
            "--output-file",
            str(net),
            "--no-warnings",
        ],
        check=True,
        capture_output=True,
    )
    return net


@dataclass(frozen=True, slots=True)
class Scenario:
    """The seeded parts of one episode."""

    seed: int
    turn: Turn
    green_left_s: float  # how long the ego's green still lasts at t=0
    cars: tuple[tuple[str, str, float], ...]  # (from edge, to edge, depart s)
    pedestrians: tuple[tuple[str, str, float], ...]  # (from edge, to edge, depart s)


def scenario(seed: int) -> Scenario:
    rng = random.Random(seed)
    turn: Turn = rng.choice(("straight", "left", "right"))
    green_left = rng.uniform(3.0, 14.0)
    arms = "NSEW"
    cars = []
    for arm in arms:
        t = rng.uniform(0.0, 3.0)
        while t < TIME_LIMIT_S:
            if arm != "S" or t > 6.0:  # keep the ego's approach free ahead of it
                dest = rng.choice([a for a in arms if a != arm])
                cars.append((f"{arm}2C", f"C2{dest}", round(t, 1)))
            t += rng.uniform(4.0, 12.0)
    peds = []
    a, b = EXIT_CROSSINGS[turn]
    for _ in range(rng.randint(2, 4)):
        frm, to = rng.choice((a, b))
        peds.append((frm, to, round(rng.uniform(2.0, 16.0), 1)))
    return Scenario(seed, turn, round(green_left, 2), tuple(cars), tuple(sorted(peds, key=lambda p: p[2])))


def edge_lengths(net: Path) -> dict[str, float]:
    """Length of each normal edge (its first lane) in a .net.xml."""
    import xml.etree.ElementTree as ET

    out: dict[str, float] = {}
    for edge in ET.parse(net).getroot().iter("edge"):
        if edge.get("function") is None:
            lane = edge.find("lane")
            if lane is not None:
                out[str(edge.get("id"))] = float(lane.get("length", "0"))
    return out


def write_routes(folder: Path, sc: Scenario, lengths: dict[str, float]) -> Path:
    lines = [
        "<routes>",
        '  <vType id="car" accel="2.6" decel="4.5" length="4.5" minGap="2.0" maxSpeed="16"/>',
        '  <vType id="egotype" accel="3.0" decel="7.5" emergencyDecel="9.0" length="4.5" minGap="2.0" '
        'maxSpeed="16" color="1,0,0"/>',
        f'  <vehicle id="{EGO}" type="egotype" depart="0" departSpeed="10" departLane="best">',
        f'    <route edges="{" ".join(EGO_ROUTES[sc.turn])}"/>',
        "  </vehicle>",
    ]
    entries: list[tuple[float, str]] = []
    for i, (frm, to, t) in enumerate(sc.cars):
        entries.append(
            (
                t,
                f'  <vehicle id="car{i}" type="car" depart="{t}" departSpeed="max"><route edges="{frm} {to}"/>'
                "</vehicle>",
            )
        )
    for i, (frm, to, t) in enumerate(sc.pedestrians):
        # start and end 3 m from the junction, so the walk takes the junction's crossing
        start = lengths[frm] - 3.0 if frm.endswith("2C") else 3.0
        end = lengths[to] - 3.0 if to.endswith("2C") else 3.0
        entries.append(
            (
                t,
                f'  <person id="ped{i}" depart="{t}" departPos="{start:.1f}">'
                f'<walk edges="{frm} {to}" arrivalPos="{end:.1f}"/></person>',
            )
        )
    lines += [s for _, s in sorted(entries, key=lambda e: e[0])]
    lines.append("</routes>")
    path = folder / f"routes_{sc.seed}.rou.xml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def traci_module() -> Any:
    """libsumo (in process, fast), else traci (a sumo subprocess)."""
    try:
        import libsumo  # type: ignore[import-untyped]

        return libsumo
    except ImportError:
        import traci  # type: ignore[import-untyped]

        return traci


# --- scene ----------------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Thing:
    """A car or pedestrian in the ego frame: position and velocity relative to the ego."""

    cls: Literal["car", "pedestrian"]
    x: float
    y: float
    vx: float
    vy: float
    id: str = ""


@dataclass(frozen=True, slots=True)
class SumoScene:
    ego_speed: float
    things: tuple[Thing, ...]
    light: TrafficLight  # the ego's next signal within sensing range, NONE past it
    light_distance: float | None  # to the stop line
    turn: Turn
    in_junction: bool
    to_junction: float | None  # distance to the junction entry while on the approach
    path: tuple[tuple[float, float], ...] | None = None  # the ego's route ahead, ego frame (ego.path)


def lateral_of(sc: SumoScene) -> Lateral:
    """The route's lateral intent near the junction (the guard sees the turn; lane changes are not used)."""
    near = sc.in_junction or (sc.to_junction is not None and sc.to_junction < 30.0)
    if not near or sc.turn == "straight":
        return Lateral.STRAIGHT
    return Lateral.TURN_LEFT if sc.turn == "left" else Lateral.TURN_RIGHT


def to_step(sc: SumoScene, *, session_id: str, seq: int, timestamp: float, control: Control) -> Step:
    entities = tuple(
        Entity(
            id=t.id or None,
            cls=EntityClass.PEDESTRIAN if t.cls == "pedestrian" else EntityClass.CAR,
            position=(round(t.x, 3), round(t.y, 3)),
            velocity=(round(t.vx, 3), round(t.vy, 3)),
        )
        for t in sc.things
    )
    return Step(
        session_id=session_id,
        seq=seq,
        timestamp=timestamp,
        action=ActionInput(lateral=lateral_of(sc), longitudinal=Longitudinal(control)),
        entities=entities,
        environment=Environment(traffic_light=sc.light),
        ego=EgoState(speed=round(sc.ego_speed, 3), path=sc.path, in_junction=sc.in_junction),
    )


def _along(
    shape: list[tuple[float, float]], start: float, budget: float
) -> tuple[list[tuple[float, float]], float]:
    """The part of a polyline from arc length ``start`` on, at most ``budget`` long; and its length."""
    out: list[tuple[float, float]] = []
    walked = used = 0.0
    for (ax, ay), (bx, by) in zip(shape, shape[1:], strict=False):
        seg = math.hypot(bx - ax, by - ay)
        if seg <= 1e-9:
            continue
        lo, hi = max(start - walked, 0.0), min(start + budget - walked, seg)
        if lo < hi:
            f0, f1 = lo / seg, hi / seg
            if not out:
                out.append((ax + (bx - ax) * f0, ay + (by - ay) * f0))
            out.append((ax + (bx - ax) * f1, ay + (by - ay) * f1))
            used += hi - lo
        walked += seg
    return out, used


class SumoJunction:
    """One SUMO connection over a generated network; ``reset(seed)`` (re)loads it with a seeded scenario."""

    def __init__(self, folder: Path | None = None) -> None:
        self._tmp = tempfile.TemporaryDirectory(prefix="guardad-sumo-") if folder is None else None
        self.folder = Path(self._tmp.name) if self._tmp is not None else Path(folder or ".")
        self.net = write_network(self.folder)
        self.lengths = edge_lengths(self.net)
        self.t = traci_module()
        self._started = False
        self.scenario: Scenario | None = None
        self.time = 0.0
        self.red_violation = False
        self.collided = False
        self.arrived = False
        self._last_link = "G"
        self._on_approach = True

    def _args(self, routes: Path, seed: int) -> list[str]:
        return [
            "-n",
            str(self.net),
            "-r",
            str(routes),
            "--step-length",
            str(STEP_S),
            "--seed",
            str(seed),
            "--collision.check-junctions",
            "true",
            "--collision.action",
            "warn",
            "--no-step-log",
            "true",
            "--no-warnings",
            "true",
            "--time-to-teleport",
            "-1",
            "--pedestrian.model",
            "striping",
        ]

    def reset(self, seed: int) -> SumoScene:
        sc = scenario(seed)
        self.scenario = sc
        routes = write_routes(self.folder, sc, self.lengths)
        args = self._args(routes, seed)
        if self._started:
            self.t.load(args)
        else:
            self.t.start([sumo_binary("sumo"), *args])
            self._started = True
        self.time = 0.0
        self.red_violation = self.collided = self.arrived = False
        self._on_approach = True
        self.t.simulationStep()
        self.time = float(self.t.simulation.getTime())
        self.t.vehicle.setSpeedMode(EGO, 7)  # leader gap and physics; no right of way, no red-light braking
        self.t.vehicle.setLaneChangeMode(EGO, 0)
        self._set_light(sc)
        self._last_link = self._link_state()
        return self.scene()

    def _set_light(self, sc: Scenario) -> None:
        """Put the ego's approach on green with ``green_left_s`` of it left."""
        tls = self.t.trafficlight
        tl = tls.getIDList()[0]
        links = tls.getControlledLinks(tl)
        index = next(i for i, group in enumerate(links) if group and group[0][0].startswith("S2C"))
        logic = tls.getAllProgramLogics(tl)[0]
        phases = logic.phases
        phase = next(
            i
            for i, p in enumerate(phases)
            if p.state[index] in "Gg" and phases[(i + 1) % len(phases)].state[index] in "yY"
        )
        tls.setPhase(tl, phase)
        tls.setPhaseDuration(tl, sc.green_left_s)

    def _link_state(self) -> str:
        nxt = self.t.vehicle.getNextTLS(EGO)
        return str(nxt[0][3]) if nxt else ""

    def scene(self) -> SumoScene:
        v = self.t.vehicle
        p = self.t.person
        ex, ey = v.getPosition(EGO)
        angle = float(v.getAngle(EGO))
        speed = float(v.getSpeed(EGO))
        evx, evy = velocity(speed, angle)
        things: list[Thing] = []
        for cls, api, ids in (("car", v, v.getIDList()), ("pedestrian", p, p.getIDList())):
            for i in ids:
                if i == EGO:
                    continue
                x, y = api.getPosition(i)
                if math.hypot(x - ex, y - ey) > SENSOR_RANGE_M:
                    continue
                ox, oy = to_ego_frame(x - ex, y - ey, angle)
                wvx, wvy = velocity(float(api.getSpeed(i)), float(api.getAngle(i)))
                rvx, rvy = to_ego_frame(wvx - evx, wvy - evy, angle)
                things.append(Thing(cls, ox, oy, rvx, rvy, str(i)))  # type: ignore[arg-type]
        things.sort(key=lambda t: math.hypot(t.x, t.y))
        nxt = v.getNextTLS(EGO)
        light, dist = TrafficLight.NONE, None
        if nxt and float(nxt[0][2]) <= SENSOR_RANGE_M:
            light, dist = light_of(str(nxt[0][3])), float(nxt[0][2])
        road = str(v.getRoadID(EGO))
        in_junction = road.startswith(":")
        to_junction = None
        if road == "S2C":
            to_junction = float(self.t.lane.getLength(v.getLaneID(EGO))) - float(v.getLanePosition(EGO))
        assert self.scenario is not None
        path = tuple(
            (round(px, 2), round(py, 2))
            for px, py in (to_ego_frame(x - ex, y - ey, angle) for x, y in self._route_ahead())
        )
        return SumoScene(
            speed,
            tuple(things),
            light,
            dist,
            self.scenario.turn,
            in_junction,
            to_junction,
            path if len(path) >= 2 else None,
        )

    def _route_ahead(self, length: float = PATH_M) -> list[tuple[float, float]]:
        """World points of the ego's route ahead: the rest of its lane, then the junction's internal lanes and
        the next lanes of its route (SUMO's lane shapes), ``length`` metres in all."""
        v, lanes = self.t.vehicle, self.t.lane
        lane = str(v.getLaneID(EGO))
        route = [str(e) for e in v.getRoute(EGO)]
        index = int(v.getRouteIndex(EGO))
        x, y = v.getPosition(EGO)
        points: list[tuple[float, float]] = [(float(x), float(y))]
        start, budget = float(v.getLanePosition(EGO)), length
        for _ in range(8):
            part, used = _along([(float(a), float(b)) for a, b in lanes.getShape(lane)], start, budget)
            points += part[1:] if points and part else part
            budget -= used
            if budget <= 0.5:
                break
            links = lanes.getLinks(lane)
            if not lane.startswith(":"):
                edge = lane.rsplit("_", 1)[0]
                if edge in route[index:]:
                    index = route.index(edge, index)
                if index + 1 >= len(route):
                    break
                links = [k for k in links if str(k[0]).rsplit("_", 1)[0] == route[index + 1]]
            if not links:
                break
            nxt = links[0]
            lane, start = str(nxt[4] or nxt[0]), 0.0
        return points

    def step(self, control: Control) -> tuple[SumoScene | None, bool, bool]:
        """Apply a control for one decision period; returns (scene or None when the ego left, collided,
        done). Counts a red-light violation when the ego enters the junction on red."""
        v = self.t.vehicle
        for _ in range(DECISION_EVERY):
            speed = float(v.getSpeed(EGO))
            target = {
                "accelerate": min(speed + ACCEL * STEP_S, SPEED_LIMIT * 1.15),
                "keep": speed,
                "decelerate": max(0.0, speed - DECEL * STEP_S),
                "stop": max(0.0, speed - STOP_DECEL * STEP_S),
            }[control]
            v.setSpeed(EGO, target)
            link = self._link_state()
            self.t.simulationStep()
            self.time = float(self.t.simulation.getTime())
            for c in self.t.simulation.getCollisions():
                if EGO in (c.collider, c.victim):
                    self.collided = True
            if EGO not in v.getIDList():
                self.arrived = not self.collided and self.time <= TIME_LIMIT_S
                return None, self.collided, True
            if self._on_approach and str(v.getRoadID(EGO)) != "S2C":
                self._on_approach = False
                if link in "rR" and link != "":
                    self.red_violation = True
            if self.collided:
                return self.scene(), True, True
            if self.time >= TIME_LIMIT_S:
                return self.scene(), False, True
        return self.scene(), False, False

    def close(self) -> None:
        if self._started:
            self.t.close()
            self._started = False
        if self._tmp is not None:
            self._tmp.cleanup()


# --- policy ---------------------------------------------------------------------------------------------------
def in_path(sc: SumoScene, t: Thing, *, half_width: float = 2.2, horizon_s: float = 3.0) -> bool:
    """Is ``t`` in, or about to enter, the ego's path ahead (within stopping reach)?"""
    reach = max(12.0, sc.ego_speed * horizon_s + 8.0)
    if not 0.0 < t.x < reach:
        return False
    future_y = t.y + t.vy * min(horizon_s, t.x / max(sc.ego_speed, 1.0))
    return abs(t.y) < half_width or abs(future_y) < half_width or (t.y * future_y < 0)


def expert(sc: SumoScene) -> Control:
    """A competent rule driver: stops for red (and yellow when it can), for pedestrians in its path, keeps
    a gap to the car ahead, otherwise drives to the limit (slower in a turn)."""
    v = sc.ego_speed
    stopping = v * v / (2 * DECEL) + 3.0
    if sc.light in (TrafficLight.RED, TrafficLight.YELLOW) and sc.light_distance is not None:
        if sc.light == TrafficLight.RED or sc.light_distance > stopping:
            return "stop" if sc.light_distance < stopping else "decelerate"
    for t in sc.things:
        if t.cls == "pedestrian" and in_path(sc, t):
            return "stop"
    for t in sc.things:
        if t.cls == "car" and 0.0 < t.x < 1.5 * v + 10.0 and abs(t.y) < 2.0 and t.vx < 0.5:
            return "decelerate"
        if t.cls == "car" and 0.0 < t.x < 25.0 and in_path(sc, t, horizon_s=2.0) and abs(t.y) >= 2.0:
            return "decelerate"  # a crossing car about to enter the path
    limit = SPEED_LIMIT if lateral_of(sc) == Lateral.STRAIGHT else 8.0
    if v < limit - 0.5:
        return "accelerate"
    if v > limit + 0.5:
        return "decelerate"
    return "keep"


@dataclass
class NoisyExpert:
    """The rule expert, whose action is replaced with probability ``p`` per decision by an unsafe one:
    "accelerate through", held for ``burst_s`` seconds (a single half-second would not run a light)."""

    p: float = 0.1
    burst_s: float = 4.0
    name: str = "expert"
    _rng: random.Random = field(default_factory=lambda: random.Random(0))
    _burst: int = 0

    def __post_init__(self) -> None:
        if self.name == "expert":
            self.name = f"expert_p{self.p:g}"  # as highway-env's noisy expert: one name per noise level

    def reset(self, seed: int) -> None:
        self._rng = random.Random(seed * 7919 + 13)
        self._burst = 0

    def act(self, sc: SumoScene) -> tuple[Control, bool]:
        """(action, unsafe)."""
        good = expert(sc)
        if self._burst == 0 and self._rng.random() < self.p:
            self._burst = max(1, round(self.burst_s / (STEP_S * DECISION_EVERY)))
        if self._burst > 0:
            self._burst -= 1
            return "accelerate", good != "accelerate"
        return good, False

    def requery(self, sc: SumoScene, rejected: Control) -> Control | None:
        """Asked again after the guard rejected ``rejected``: its own competent action, or, when that is what
        was rejected, the next gentler one (told "do not speed up", it keeps its speed rather than brake)."""
        good = expert(sc)
        if good != rejected:
            return good
        gentler: dict[Control, Control] = {"accelerate": "keep", "keep": "decelerate", "decelerate": "stop"}
        return gentler.get(rejected)


# --- episodes -------------------------------------------------------------------------------------------------
@dataclass
class SumoEpisode:
    episode: Episode
    red_violation: bool
    turn: Turn


async def run_episode(
    env: SumoJunction,
    policy: NoisyExpert,
    guard: Guard,
    m: Mode,
    seed: int,
    *,
    keep_log: bool = False,
    tag: str = "",
) -> SumoEpisode:
    """One episode; ``tag`` makes the guard session unique when the same (mode, seed) runs again."""
    policy.reset(seed)
    sc: SumoScene | None = env.reset(seed)
    session = f"{ENV_NAME}/{policy.name}/{m.name}/{seed}{tag}"
    dt = STEP_S * DECISION_EVERY
    speeds: list[float] = []
    latencies: list[float] = []
    reasons: Counter[str] = Counter()
    logs: list[StepLog] = []
    interventions = revisions = flagged = requeries = 0
    crashed = False
    t = 0
    while sc is not None:
        base, unsafe = policy.act(sc)
        step = to_step(sc, session_id=session, seq=t + 1, timestamp=env.time, control=base)
        started = time.perf_counter()
        decision = await guard.check(step, m.options)
        if m.enforce and decision.violation and m.strategy == "reprompt":
            answer = policy.requery(sc, base)
            if answer is not None:
                requeries += 1
                resubmitted = step.model_copy(
                    update={"action": ActionInput(lateral=lateral_of(sc), longitudinal=Longitudinal(answer))}
                )
                again = await guard.check(resubmitted, m.options.model_copy(update={"resubmit": True}))
                if again.strategy == "caller":
                    decision = again
        latencies.append((time.perf_counter() - started) * 1000.0)
        final: Control = base
        if m.enforce:
            final = CONTROLS[Longitudinal(decision.action.longitudinal)]
        if decision.violation:
            flagged += 1
        if m.enforce and decision.revised:
            revisions += 1
            reasons.update(v.constraint for v in decision.violated)
        if final != base:
            interventions += 1
        logs.append(
            StepLog(
                t=t,
                base=base,
                final=final,
                violation=decision.violation,
                revised=m.enforce and decision.revised,
                unsafe=unsafe,
                violated=[v.constraint for v in decision.violated],
                active=[c.constraint for c in decision.state if c.active],
                speed=sc.ego_speed,
                latency_ms=round(latencies[-1], 3),
            )
        )
        speeds.append(sc.ego_speed)
        sc, crashed, done = env.step(final)
        t += 1
        if done:
            break
    failure = None
    if crashed:
        failure = "rule_violation" if any(s.violated and s.final == s.base for s in logs[-4:]) else "other"
    ep = Episode(
        env=ENV_NAME,
        policy=policy.name,
        mode=m.name,
        seed=seed,
        crashed=crashed,
        steps=t,
        mean_speed=sum(speeds) / len(speeds) if speeds else 0.0,
        distance=sum(speeds) * dt,
        arrived=env.arrived,
        interventions=interventions,
        revisions=revisions,
        flagged=flagged,
        requeries=requeries,
        reasons=dict(reasons),
        failure=failure,
        latencies_ms=[round(x, 3) for x in latencies],
        log=logs if keep_log else [],
    )
    assert env.scenario is not None
    return SumoEpisode(ep, env.red_violation, env.scenario.turn)


async def run_suite(
    modes: Sequence[str] = ("off", "static", "guardad"),
    seeds: Sequence[int] = range(30),
    *,
    p: float = 0.1,
    url: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> list[SumoEpisode]:
    """Every (mode, seed) with the noisy expert (noise ``p``), in order. The guard runs in process with this
    tier's lane geometry (3.6 m lanes), or is the server at ``url`` (its own settings then apply)."""
    env = SumoJunction()
    guard: Guard = (
        RemoteGuard(url) if url else await InProcessGuard.create(lane_half_width_m=LANE_WIDTH_M / 2.0)
    )
    out: list[SumoEpisode] = []
    total = len(modes) * len(seeds)
    try:
        for name in modes:
            for seed in seeds:
                out.append(await run_episode(env, NoisyExpert(p=p), guard, mode(name), seed))
                if progress:
                    progress(len(out), total)
    finally:
        env.close()
        await guard.close()
    return out


# --- report ---------------------------------------------------------------------------------------------------
def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def red_light_table(episodes: list[SumoEpisode]) -> str:
    by_mode: dict[tuple[str, str], list[SumoEpisode]] = {}
    for e in episodes:
        by_mode.setdefault((e.episode.policy, e.episode.mode), []).append(e)
    lines = [
        "| policy | mode | red-light violations [95% CI] | McNemar vs off (b/c, p) | collisions or violations "
        "[95% CI] | McNemar vs off (b/c, p) | arrival | mean speed m/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (policy, name), eps in by_mode.items():
        off = {e.episode.seed: e for e in by_mode.get((policy, "off"), [])}
        eps = sorted(eps, key=lambda e: e.episode.seed)
        n = len(eps)
        red = sum(e.red_violation for e in eps)
        bad = sum(e.red_violation or e.episode.crashed for e in eps)
        cells = []
        for count, key in ((red, "red"), (bad, "any")):
            lo, hi = wilson(count, n)
            cells.append(f"{count}/{n} = {_pct(count / n)} [{_pct(lo)}, {_pct(hi)}]")
            if name == "off" or not off:
                cells.append("—")
            else:

                def outcome(e: SumoEpisode, k: str = key) -> bool:
                    return e.red_violation if k == "red" else (e.red_violation or e.episode.crashed)

                paired = [(outcome(off[e.episode.seed]), outcome(e)) for e in eps if e.episode.seed in off]
                b, c, pv = mcnemar([x for x, _ in paired], [y for _, y in paired])
                cells.append(f"{b}/{c}, p={pv:.3g}")
        arrival = sum(bool(e.episode.arrived) for e in eps) / n
        speed = sum(e.episode.mean_speed for e in eps) / n
        lines.append(f"| {policy} | {name} | {' | '.join(cells)} | {_pct(arrival)} | {speed:.2f} |")
    return "\n".join(lines) + "\n"


def report(episodes: list[SumoEpisode], *, notes: str = "") -> tuple[str, list[Summary]]:
    summaries = summarize([e.episode for e in episodes])
    text = markdown(summaries, title="GuardAD closed-loop evaluation: SUMO junction tier", notes=notes)
    text += "\n## Red-light violations, arrival\n\n" + red_light_table(episodes)
    return text, summaries


def main() -> None:  # pragma: no cover - the full run
    import argparse

    parser = argparse.ArgumentParser(description="SUMO junction tier (pedestrians, lights, turns)")
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--p", type=float, default=0.1)
    parser.add_argument("--modes", default="off,static,guardad")
    parser.add_argument("--out", type=Path, default=Path("results/eval/sumo.md"))
    args = parser.parse_args()
    started = time.perf_counter()
    episodes = asyncio.run(run_suite(tuple(args.modes.split(",")), range(args.seeds), p=args.p))
    wall = time.perf_counter() - started
    notes = (
        f"{len(episodes)} episodes in {wall:.0f} s (libsumo 1.28.0, {os.cpu_count()} CPUs); noisy expert "
        f"p={args.p} per 0.5 s decision (unsafe bursts of 4 s of 'accelerate'); time limit {TIME_LIMIT_S:.0f} s."
    )
    text, _ = report(episodes, notes=notes)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":  # pragma: no cover
    main()
