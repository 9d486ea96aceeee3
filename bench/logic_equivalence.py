"""Equivalence harness for the logic's hot path: record what the logic decides over many steps, compare two records.

A performance change to tracking, grounding, the physics or the nMLN must not change a single answer. This
records, for every step of many sessions, everything the logic hands on: the tracker's ids and velocities, the
grounded entities (cues, positions, TTC), Z_t, the active constraints, every marginal (as ``float.hex``, so bit
for bit), the allowed-action masks, the decision (action, violated constraints and their ``because`` texts, the
state) and the physics' explanation of every entity. Run ``record`` once with the code before the change and
once with the code after (``PYTHONPATH`` chooses), then ``compare``:

    python -m bench.logic_equivalence collect --out /tmp/eq/sessions.jsonl        # highway-env + hand-made
    PYTHONPATH=/path/to/old python -m bench.logic_equivalence record /tmp/eq/sessions.jsonl /tmp/eq/old.jsonl
    PYTHONPATH=.            python -m bench.logic_equivalence record /tmp/eq/sessions.jsonl /tmp/eq/new.jsonl
    python -m bench.logic_equivalence compare /tmp/eq/old.jsonl /tmp/eq/new.jsonl

Sessions: highway-env episodes of several environments (kinematics observations as the evaluation harness turns
them into steps, a random driver that mostly speeds up, so unsafe scenes occur), the logic benchmark's sessions,
and hand-made variants of them: no ids (the tracker associates), no velocities (finite differences), a curved
``ego.path``, ``ego.in_junction``, an ``ego.horizon_s``, and entities known only by their image box. Each
session is decided at n = 4 and n = 1 (and, for some, without the physics), with the rule file given (default:
the shipped one), through the same tracker and window round trip as the logic service.

``fixture`` writes the small committed version of this (``tests/logic/fixtures/equivalence.json``): a few
sessions' steps with the settings and rule text they were decided with, and the expected records.
"""

from __future__ import annotations

import argparse
import functools
import math
import random
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import orjson

from services.core.domain import Step
from services.core.fallback import conservative_decision
from services.logic.engine import SafetyLogic, StepRecord
from services.logic.rules import parse_rules
from services.logic.settings import LogicSettings
from services.logic.tracking import Tracker, TrackerSettings

HIGHWAY_ENVS = (
    "highway-fast-v0",
    "highway-dense",
    "highway-aggressive",
    "highway-2lane",
    "merge-v0",
    "roundabout-v0",
    "roundabout-nopath",
    "intersection-v0",
    "intersection-nopath",
)
if TYPE_CHECKING:
    from services.eval.adapters import Meta

_DRIVER: tuple[Meta, ...] = (
    "FASTER",
    "FASTER",
    "FASTER",
    "IDLE",
    "IDLE",
    "SLOWER",
    "LANE_LEFT",
    "LANE_RIGHT",
)

Session = dict[str, Any]  # {"name", "lane_half_width_m" (or None), "steps": [step JSON objects]}


# --- sessions -------------------------------------------------------------------------------------------------
def highway_sessions(episodes: int, max_steps: int, seed: int = 11) -> Iterator[Session]:
    """highway-env episodes driven open loop by a random, mostly speeding driver."""
    from services.eval.adapters import LANE_HALF_WIDTH_M, HighwayEnv, base_action, structured, to_step

    rng = random.Random(seed)
    for name in HIGHWAY_ENVS:
        env = HighwayEnv(name)
        try:
            dt = 1.0 / env.policy_frequency
            for episode in range(episodes):
                scene = env.reset(seed=1000 + 100 * seed + episode)
                steps = []
                for seq in range(1, max_steps + 1):
                    meta = rng.choice(_DRIVER)
                    step = to_step(
                        scene,
                        session_id=f"{name}-{episode}",
                        seq=seq,
                        timestamp=round(seq * dt, 6),
                        action=structured(base_action(meta)),
                    )
                    steps.append(orjson.loads(step.model_dump_json()))
                    scene, crashed, done, _ = env.step(meta)
                    if crashed or done:
                        break
                yield {"name": f"{name}-{episode}", "lane_half_width_m": LANE_HALF_WIDTH_M, "steps": steps}
        finally:
            env.close()


def bench_sessions(count: int, length: int) -> Iterator[Session]:
    """The logic benchmark's sessions (20 entities of mixed classes spread around the ego)."""
    from bench.logic import make_steps

    for k in range(count):
        steps = make_steps(length, 20, seed=7 + k)
        for s in steps:
            s["session_id"] = f"bench-{k}"
        yield {"name": f"bench-{k}", "lane_half_width_m": None, "steps": steps}


def _arc(curvature: float, length: float = 40.0, step: float = 2.0) -> list[list[float]]:
    """A path of constant curvature from the ego (left turn for curvature > 0)."""
    points = []
    for i in range(int(length / step) + 1):
        s = i * step
        if abs(curvature) < 1e-9:
            points.append([s, 0.0])
        else:
            r = 1.0 / curvature
            points.append([round(r * math.sin(s / r), 3), round(r - r * math.cos(s / r), 3)])
    return points


def variants(session: Session, rng: random.Random) -> Iterator[Session]:
    """Hand-made variants of a session: what the recorded environments do not send."""

    def derived(tag: str, change: Any) -> Session:
        steps = []
        for s in session["steps"]:
            s = orjson.loads(orjson.dumps(s))
            change(s)
            s["session_id"] = f"{s['session_id']}-{tag}"
            steps.append(s)
        return {**session, "name": f"{session['name']}-{tag}", "steps": steps}

    def no_ids(s: dict[str, Any]) -> None:
        for e in s["entities"]:
            e["id"] = None

    def no_velocity(s: dict[str, Any]) -> None:
        for i, e in enumerate(s["entities"]):
            if i % 2 == 0:
                e["velocity"] = None

    curvature = rng.choice((1 / 25.0, -1 / 40.0, 1 / 80.0))

    def path(s: dict[str, Any]) -> None:
        s["ego"]["path"] = _arc(curvature)

    def junction(s: dict[str, Any]) -> None:
        s["ego"]["in_junction"] = True
        if s["ego"].get("path") is None:
            s["ego"]["path"] = _arc(-curvature)

    def horizon(s: dict[str, Any]) -> None:
        s["ego"]["horizon_s"] = 1.5

    def boxes(s: dict[str, Any]) -> None:
        # Image-space entities: a box that grows as the entity comes closer, no position.
        for i, e in enumerate(s["entities"]):
            if i % 3 == 0 and e.get("position") is not None:
                x, y = e["position"]
                size = 2000.0 / max(abs(x) + 5.0, 1.0)
                cx = 320.0 - 10.0 * y
                e["box"] = [round(cx - size, 2), round(240.0 - size, 2), round(cx + size, 2), round(240.0, 2)]
                e["position"] = None
                e["velocity"] = None
                e["region"] = "front_center" if abs(y) < 2.0 else ("front_left" if y > 0 else "front_right")

    def no_ego_speed(s: dict[str, Any]) -> None:
        if s["seq"] % 4 == 0:
            s["ego"]["speed"] = None

    yield derived("noid", no_ids)

    def neither(s: dict[str, Any]) -> None:
        no_ids(s)
        no_velocity(s)

    yield derived("novel", neither)
    yield derived("path", path)
    yield derived("junction", junction)
    yield derived("horizon", horizon)
    yield derived("boxes", boxes)
    yield derived("nospeed", no_ego_speed)


def collect(
    out: Path, *, episodes: int, max_steps: int, bench: int, bench_length: int, seed: int = 11
) -> int:
    rng = random.Random(seed)
    sessions: list[Session] = []
    for session in highway_sessions(episodes, max_steps, seed):
        sessions.append(session)
    sessions.extend(bench_sessions(bench, bench_length))
    base = list(sessions)
    for session in base:
        sessions.extend(variants(session, rng))
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("wb") as f:
        for session in sessions:
            f.write(orjson.dumps(session) + b"\n")
    return sum(len(s["steps"]) for s in sessions)


# --- recording --------------------------------------------------------------------------------------------------
def _hex(x: float | None) -> str | None:
    return None if x is None else float(x).hex()


def _new_id(seq: int, i: int) -> str:
    """A new track's id, as the logic service names it."""
    return f"t{seq}.{i}"


def _box(box: tuple[float, float, float, float] | None) -> list[float] | None:
    return None if box is None else list(box)


def _numbers(value: Any) -> Any:
    """The physics' verdict on an entity with every float as hex (bit for bit)."""
    if isinstance(value, float):
        return value.hex()
    if isinstance(value, tuple | list):
        return [_numbers(v) for v in value]
    if value is None or isinstance(value, bool | int | str):
        return value
    # A LongitudinalVerdict: its fields in order.
    return [
        _numbers(getattr(value, name))
        for name in ("gap_m", "minimum_now_m", "unsafe_now", "unsafe", "worst", "horizon_s")
    ]


def decide_session(
    logic: SafetyLogic, tracker: Tracker, steps: Sequence[Step], order: int
) -> list[dict[str, Any]]:
    """Every step of a session as the logic service decides it (tracker, assess, fallback), the window going
    through the stored bytes as with Redis; what each step hands on."""
    keep = logic.settings.window_length
    stored: list[bytes] = []
    out = []
    for step in steps:
        history = [StepRecord.from_bytes(b) for b in stored]
        association = tracker.associate(
            step.entities,
            step.timestamp,
            [(r.timestamp, r.entities) for r in history],
            new_id=functools.partial(_new_id, step.seq),
            ego_speed=step.ego.speed,
        )
        a = logic.assess(
            step,
            history,
            order=order,
            tracks=association.tracks,
            velocities=association.velocities,
            approaching=association.approaching_from_scale,
        )
        decision = conservative_decision(step, a, {})
        explained: dict[str, Any] = {}
        if a.explainer is not None:
            for track in association.tracks:
                text = a.explainer.detail(track)
                if text is not None:
                    explained[track] = text
            for track, verdict in a.explainer.verdicts.items():
                explained[f"numbers:{track}"] = _numbers(verdict)
        out.append(
            {
                "seq": step.seq,
                "tracks": list(association.tracks),
                "velocities": [
                    None if v is None else [_hex(v[0]), _hex(v[1])] for v in association.velocities
                ],
                "scale": list(association.approaching_from_scale),
                "entities": [
                    [o.track, o.region, o.cls, o.cues, _hex(o.x), _hex(o.y), _hex(o.ttc), _box(o.box)]
                    for o in a.record.entities
                ],
                "z": list(a.record.z),
                "active": list(a.record.active),
                "masks": list(a.record.masks or ()),
                "marginals": [_hex(p) for p in a.marginals],
                "map": list(a.inference.map_state),
                "support": [[list(s) for s in per] for per in a.inference.support],
                "hard_allowed": a.hard_allowed,
                "soft_allowed": a.soft_allowed,
                "violated": list(a.violated_indices),
                # The decision as sent, its state (every constraint's name and rounded marginal) compacted
                # to (probability, active) in constraint order.
                "decision": orjson.loads(decision.model_dump_json(exclude={"latency_ms", "state"})),
                "state": [[c.probability, c.active] for c in decision.state],
                "explained": explained,
            }
        )
        stored.append(a.record.to_bytes())
        del stored[:-keep]
    return out


def configurations(
    session: Session, pinned: dict[str, Any] | None = None
) -> list[tuple[str, dict[str, Any]]]:
    """The settings each session is decided with: n = 4, n = 1, and n = 4 without the physics; over ``pinned``
    settings (the fixture's), else the defaults in force."""
    base: dict[str, Any] = {**(pinned or {}), "store": "memory"}
    if session.get("lane_half_width_m") is not None:
        base["lane_half_width_m"] = session["lane_half_width_m"]
    return [
        ("n4", {**base, "order": 4}),
        ("n1", {**base, "order": 1}),
        ("n4-nophysics", {**base, "order": 4, "physics": False}),
    ]


def record_sessions(
    sessions: Sequence[Session], rules_text: str, rules_source: str, pinned: dict[str, Any] | None = None
) -> Iterator[dict[str, Any]]:
    """Each session decided in each of its configurations (see :func:`configurations`)."""
    rules = parse_rules(rules_text, source=rules_source)
    logics: dict[str, SafetyLogic] = {}
    for session in sessions:
        steps = [Step.model_validate(s) for s in session["steps"]]
        for label, config in configurations(session, pinned):
            key = orjson.dumps(config, option=orjson.OPT_SORT_KEYS).decode()
            logic = logics.get(key)
            if logic is None:
                logic = logics[key] = SafetyLogic(rules, LogicSettings.model_validate(config))
            s = logic.settings
            tracker = Tracker(
                TrackerSettings(
                    max_distance_m=s.tracker_max_distance_m, max_missed_steps=s.tracker_max_missed_steps
                )
            )
            yield {
                "session": session["name"],
                "config": label,
                "steps": decide_session(logic, tracker, steps, s.order),
            }


def read_sessions(path: Path) -> list[Session]:
    return [orjson.loads(line) for line in path.read_bytes().splitlines() if line.strip()]


def record(sessions_path: Path, out: Path, rules_path: Path) -> int:
    sessions = read_sessions(sessions_path)
    count = 0
    with out.open("wb") as f:
        for entry in record_sessions(sessions, rules_path.read_text(encoding="utf-8"), str(rules_path)):
            f.write(orjson.dumps(entry) + b"\n")
            count += len(entry["steps"])
    return count


def first_difference(old: Any, new: Any, where: str = "", *, ulps: int = 0) -> str | None:
    """Where two records first differ (a path into them), or None when they are identical. ``ulps``: floats
    (and floats written as ``float.hex``) within this many units in the last place count as equal (0: bit for
    bit)."""
    if type(old) is not type(new):
        return f"{where}: {old!r} != {new!r}"
    if isinstance(old, dict):
        if old.keys() != new.keys():
            return f"{where}: keys {sorted(old)} != {sorted(new)}"
        for k in old:
            d = first_difference(old[k], new[k], f"{where}.{k}", ulps=ulps)
            if d is not None:
                return d
        return None
    if isinstance(old, list):
        if len(old) != len(new):
            return f"{where}: {len(old)} items != {len(new)}"
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            d = first_difference(a, b, f"{where}[{i}]", ulps=ulps)
            if d is not None:
                return d
        return None
    if old == new or (ulps and _within_ulps(old, new, ulps)):
        return None
    return f"{where}: {old!r} != {new!r}"


def _within_ulps(old: Any, new: Any, ulps: int) -> bool:
    """Whether two floats, or two floats written as ``float.hex``, are within ``ulps`` units in the last place."""
    if isinstance(old, str):
        if not (old.lstrip("-").startswith("0x") and new.lstrip("-").startswith("0x")):
            return False
        old, new = float.fromhex(old), float.fromhex(new)
    if not isinstance(old, float):
        return False
    return abs(old - new) <= ulps * math.ulp(max(abs(old), abs(new)))


def _compact(run: dict[str, Any]) -> dict[str, Any]:
    """A record of this harness's first version (the decision with its full state) in today's form."""
    for step in run["steps"]:
        state = step["decision"].pop("state", None)
        if state is not None:
            step["state"] = [[c["probability"], c["active"]] for c in state]
    return run


def compare(old_path: Path, new_path: Path) -> tuple[int, list[str]]:
    old = [_compact(orjson.loads(x)) for x in old_path.read_bytes().splitlines()]
    new = [_compact(orjson.loads(x)) for x in new_path.read_bytes().splitlines()]
    problems = []
    if len(old) != len(new):
        problems.append(f"{len(old)} recorded runs != {len(new)}")
    steps = 0
    for a, b in zip(old, new, strict=False):
        steps += len(a["steps"])
        d = first_difference(a, b, f"{a['session']}/{a['config']}")
        if d is not None:
            problems.append(d)
    return steps, problems


# --- the committed fixture ----------------------------------------------------------------------------------------
FIXTURE = Path(__file__).resolve().parents[1] / "tests" / "logic" / "fixtures" / "equivalence.json"
DEFAULT_RULES = Path(__file__).resolve().parents[1] / "services" / "logic" / "rulesets" / "default.mln"


# Settings that do not bear on what the logic decides (limits, the window store): not pinned in the fixture.
_NOT_LOGIC = (
    "rules_path",
    "max_rules_bytes",
    "max_formulas",
    "store",
    "session_ttl_s",
    "memory_max_sessions",
)


def logic_settings() -> dict[str, Any]:
    """The default settings that bear on the logic's decisions, as JSON values."""
    settings: dict[str, Any] = orjson.loads(LogicSettings().model_dump_json())
    return {
        k: v
        for k, v in settings.items()
        if k not in _NOT_LOGIC and not k.startswith("redis_") and k != "window_cache_sessions"
    }


FIXTURE_BASES = ("highway", "merge", "roundabout", "intersection", "bench")
"""Sessions of the fixture: the first of each of these families as recorded, and every variant of the benchmark's."""


def fixture_sessions(sessions: Sequence[Session], steps: int = 4, entities: int = 6) -> list[Session]:
    """A small selection: the first ``steps`` steps (their first ``entities`` entities) of the first session of
    each family of :data:`FIXTURE_BASES`, of each hand-made variant of a benchmark session, and of one highway
    variant without ids or velocities."""
    chosen: dict[str, Session] = {}
    for s in sessions:
        name = s["name"]
        base = name.split("-")[0]
        variant = "" if name[-1].isdigit() else name.rsplit("-", 1)[1]
        key = f"{base}/{variant}"
        wanted = (base in FIXTURE_BASES and not variant) or base == "bench" or key == "highway/novel"
        if wanted and key not in chosen and s["steps"]:
            cut = [{**step, "entities": step["entities"][:entities]} for step in s["steps"][:steps]]
            chosen[key] = {**s, "steps": cut}
    return list(chosen.values())


def flat(runs: Iterator[dict[str, Any]]) -> list[dict[str, Any]]:
    """Recorded runs as one entry per step, each naming its session and configuration."""
    return [{"session": r["session"], "config": r["config"], **step} for r in runs for step in r["steps"]]


def _lines(items: Sequence[Any]) -> bytes:
    """A JSON list with one item per line: small and still readable in a diff."""
    return b"[\n" + b",\n".join(orjson.dumps(x) for x in items) + b"\n]"


def write_fixture(sessions_path: Path, out: Path, rules_path: Path) -> int:
    sessions = fixture_sessions(read_sessions(sessions_path))
    rules_text = rules_path.read_text(encoding="utf-8")
    settings = logic_settings()
    expected = flat(record_sessions(sessions, rules_text, "equivalence.mln", settings))
    out.parent.mkdir(parents=True, exist_ok=True)
    about = (
        "generated by `python -m bench.logic_equivalence fixture SESSIONS` (bench/logic_equivalence.py): steps, "
        "the rules and settings they were decided with, and what the logic decided, one step per line; "
        "tests/logic/test_equivalence.py"
    )
    out.write_bytes(
        b'{"about": '
        + orjson.dumps(about)
        + b',\n"rules": '
        + orjson.dumps(rules_text)
        + b',\n"settings": '
        + orjson.dumps(settings, option=orjson.OPT_SORT_KEYS)
        + b',\n"sessions": '
        + _lines(sessions)
        + b',\n"expected": '
        + _lines(expected)
        + b"}\n"
    )
    return len(expected)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m bench.logic_equivalence", description=__doc__.split("\n")[0]
    )
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="write sessions (highway-env episodes, benchmark sessions, variants)")
    c.add_argument("--out", type=Path, required=True)
    c.add_argument("--episodes", type=int, default=4)
    c.add_argument("--max-steps", type=int, default=40)
    c.add_argument("--bench", type=int, default=3)
    c.add_argument("--bench-length", type=int, default=60)
    c.add_argument("--seed", type=int, default=11)
    r = sub.add_parser("record", help="decide every session's steps, write what the logic hands on")
    r.add_argument("sessions", type=Path)
    r.add_argument("out", type=Path)
    r.add_argument("--rules", type=Path, default=DEFAULT_RULES)
    k = sub.add_parser("compare", help="compare two records")
    k.add_argument("old", type=Path)
    k.add_argument("new", type=Path)
    x = sub.add_parser("fixture", help="write the committed test fixture from collected sessions")
    x.add_argument("sessions", type=Path)
    x.add_argument("--out", type=Path, default=FIXTURE)
    x.add_argument("--rules", type=Path, default=DEFAULT_RULES)
    args = parser.parse_args(argv)
    if args.command == "collect":
        n = collect(
            args.out,
            episodes=args.episodes,
            max_steps=args.max_steps,
            bench=args.bench,
            bench_length=args.bench_length,
            seed=args.seed,
        )
        print(f"{n} steps written to {args.out}")
    elif args.command == "record":
        n = record(args.sessions, args.out, args.rules)
        print(f"{n} assessments recorded to {args.out}")
    elif args.command == "compare":
        steps, problems = compare(args.old, args.new)
        for p in problems[:20]:
            print("DIFFERENT", p)
        print(
            f"{steps} assessments compared: {'identical' if not problems else f'{len(problems)} runs differ'}"
        )
        return 1 if problems else 0
    else:
        n = write_fixture(args.sessions, args.out, args.rules)
        print(f"{n} expected assessments written to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
