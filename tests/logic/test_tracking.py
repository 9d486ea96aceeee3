"""The multi-object tracker on synthetic multi-step scenes: stable ids, motion estimates, occlusion, gating."""

from __future__ import annotations

import math
import random
from collections.abc import Sequence

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.core.domain import Entity, EntityClass, Region
from services.logic import tracking
from services.logic import vocabulary as vocab
from services.logic.features import Observed
from services.logic.tracking import Association, Tracker, TrackerSettings

CAR, TRUCK, PED, CYC = EntityClass.CAR, EntityClass.TRUCK, EntityClass.PEDESTRIAN, EntityClass.CYCLIST
Box = tuple[float, float, float, float]


def ent(
    cls: EntityClass,
    position: tuple[float, float] | None = None,
    *,
    box: Box | None = None,
    id: str | None = None,
    velocity: tuple[float, float] | None = None,
    region: Region | None = None,
) -> Entity:
    return Entity(cls=cls, position=position, box=box, id=id, velocity=velocity, region=region)


def observed(entity: Entity, track: str) -> Observed:
    """What the window would keep of an entity (cues do not matter to the tracker)."""
    x, y = entity.position if entity.position is not None else (None, None)
    region = entity.region if entity.region is not None else Region.FRONT_CENTER
    return Observed(
        track, vocab.REGIONS.index(region), vocab.CLASSES.index(entity.cls), 1, x, y, None, entity.box
    )


class Session:
    """Drives the tracker step by step the way the logic service does: the window keeps the observed steps."""

    def __init__(self, tracker: Tracker | None = None, window: int = 8) -> None:
        self.tracker = tracker or Tracker()
        self.window = window
        self.history: list[tuple[float, tuple[Observed, ...]]] = []
        self.seq = 0

    def step(self, t: float, entities: Sequence[Entity], ego_speed: float | None = None) -> Association:
        seq = self.seq
        result = self.tracker.associate(
            entities, t, self.history, new_id=lambda i: f"_{seq}_{i}", ego_speed=ego_speed
        )
        assert len(result.tracks) == len(entities) == len(set(result.tracks))
        assert len(result.velocities) == len(result.approaching_from_scale) == len(entities)
        self.history.append(
            (t, tuple(observed(e, tr) for e, tr in zip(entities, result.tracks, strict=True)))
        )
        del self.history[: -self.window]
        self.seq += 1
        return result


def shuffled(entities: list[tuple[str, Entity]], rng: random.Random) -> tuple[list[str], list[Entity]]:
    """Entities in a random order, so association cannot lean on the order of detections."""
    order = entities[:]
    rng.shuffle(order)
    return [name for name, _ in order], [e for _, e in order]


def run_scene(
    frames: Sequence[list[tuple[str, Entity]]], dt: float, *, seed: int = 0, ego_speed: float | None = None
) -> tuple[list[dict[str, str]], list[dict[str, tuple[float, float] | None]]]:
    """Per frame: ground-truth name -> track id, and name -> velocity estimate."""
    rng = random.Random(seed)
    session = Session()
    ids, vels = [], []
    for k, frame in enumerate(frames):
        names, entities = shuffled(frame, rng)
        result = session.step(k * dt, entities, ego_speed)
        ids.append(dict(zip(names, result.tracks, strict=True)))
        vels.append(dict(zip(names, result.velocities, strict=True)))
    return ids, vels


def assert_stable(ids: list[dict[str, str]]) -> None:
    for name in ids[0]:
        assert {frame[name] for frame in ids if name in frame} == {ids[0][name]}, name


PARKED = [(10.0, 3.0), (16.0, 3.0), (22.0, 3.0), (10.0, -3.0), (16.0, -3.0), (28.0, -3.0)]


@pytest.mark.parametrize("ego_speed", [0.0, 8.0])
def test_pedestrian_crossing_among_parked_cars(ego_speed: float) -> None:
    dt, vy = 0.25, -1.4
    noise = random.Random(1)
    frames = []
    for k in range(6):
        t = k * dt
        frame = [
            (f"car{j}", ent(CAR, (x - ego_speed * t + noise.gauss(0, 0.02), y + noise.gauss(0, 0.02))))
            for j, (x, y) in enumerate(PARKED)
        ]
        ped = (13.0 - ego_speed * t + noise.gauss(0, 0.02), 2.5 + vy * t + noise.gauss(0, 0.02))
        frames.append([*frame, ("ped", ent(PED, ped))])
    ids, vels = run_scene(frames, dt, ego_speed=ego_speed)
    assert_stable(ids)
    assert all(v is None for v in vels[0].values())
    for frame in vels[1:]:
        v = frame["ped"]
        assert v is not None
        assert v[1] < 0 and v[1] == pytest.approx(vy, abs=0.3)
        assert v[0] == pytest.approx(-ego_speed, abs=0.3)
        for j in range(len(PARKED)):
            car = frame[f"car{j}"]
            assert car is not None and abs(car[1]) < 0.4


def test_cut_in_from_the_left_lane() -> None:
    dt = 0.2
    # name: (x0, y0, vx, vy) relative to the ego; "cutter" drifts from the left lane into the ego lane.
    motion = {
        "lead": (20.0, 0.0, 0.0, 0.0),
        "cutter": (12.0, 3.5, 1.0, -1.5),
        "left": (26.0, 3.5, 0.5, 0.0),
        "right": (15.0, -3.5, -0.5, 0.0),
        "rear": (-12.0, 0.0, 0.3, 0.0),
    }
    frames = [
        [(name, ent(CAR, (x + vx * k * dt, y + vy * k * dt))) for name, (x, y, vx, vy) in motion.items()]
        for k in range(8)
    ]
    ids, vels = run_scene(frames, dt)
    assert_stable(ids)
    for frame in vels[1:]:
        cutter = frame["cutter"]
        assert cutter is not None and cutter[1] == pytest.approx(-1.5, abs=1e-6)
        assert cutter[0] == pytest.approx(1.0, abs=1e-6)
        for name in ("lead", "left", "right", "rear"):
            v = frame[name]
            assert v is not None and v[1] == pytest.approx(0.0, abs=1e-6)


def crossing(t: float) -> tuple[float, float]:
    return (15.0, 3.0 - 1.5 * t)


@pytest.mark.parametrize(("missing", "same_id"), [(1, True), (2, True), (3, True), (4, False)])
def test_occluded_pedestrian_is_reidentified_within_max_missed_steps(missing: int, same_id: bool) -> None:
    dt = 0.25
    session = Session()
    parked = [ent(CAR, (20.0, -3.0)), ent(CAR, (26.0, -3.0))]
    first = session.step(0.0, [*parked, ent(PED, crossing(0.0))]).tracks[2]
    session.step(dt, [*parked, ent(PED, crossing(dt))])
    for k in range(2, 2 + missing):
        session.step(k * dt, parked)
    t = (2 + missing) * dt
    # Besides it, a new pedestrian stands where the occluded one was last seen: the prediction must win.
    result = session.step(t, [*parked, ent(PED, (15.0, crossing(dt)[1])), ent(PED, crossing(t))])
    assert (result.tracks[3] == first) is same_id
    assert result.tracks[2] != first
    if same_id:
        v = result.velocities[3]
        assert v is not None and v[1] == pytest.approx(-1.5, abs=1e-6)


def test_stale_track_is_dropped_while_a_fresh_one_is_still_being_built() -> None:
    # The fresh car has a single observation, so the history scan goes on past max_missed_steps: the
    # pedestrian last seen 4 steps ago must still not be a candidate.
    ped, car = ent(PED, (10.0, 0.0)), ent(CAR, (30.0, 3.0))
    history = [(0.0, (observed(ped, "p"),)), (0.1, ()), (0.2, ()), (0.3, ()), (0.4, (observed(car, "c"),))]
    result = Tracker().associate([ped, car], 0.5, history, new_id=lambda i: f"n{i}")
    assert result.tracks == ("n0", "c")


def test_two_pedestrians_crossing_paths_do_not_swap() -> None:
    dt = 0.2
    frames = [
        [
            ("a", ent(PED, (10.0, 3.0 - 1.5 * k * dt))),
            ("b", ent(PED, (10.6, -3.0 + 1.5 * k * dt))),
        ]
        for k in range(20)
    ]
    ids, vels = run_scene(frames, dt)
    assert_stable(ids)
    for frame in vels[1:]:
        a, b = frame["a"], frame["b"]
        assert a is not None and b is not None and a[1] < 0 < b[1]


@pytest.mark.parametrize("seed", range(6))
def test_pedestrian_and_cyclist_meeting_at_one_point_keep_their_ids(seed: int) -> None:
    # At k = 5 both stand at exactly (10, 0): geometry cannot tell them apart there, the class does.
    dt = 0.2
    frames = [
        [
            ("ped", ent(PED, (10.0, 1.5 - 1.5 * k * dt))),
            ("bike", ent(CYC, (10.0, -3.0 + 3.0 * k * dt))),
        ]
        for k in range(10)
    ]
    ids, _ = run_scene(frames, dt, seed=seed)
    assert_stable(ids)


def grown(box: Box, factor: float) -> Box:
    cx, cy, w, h = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2, box[2] - box[0], box[3] - box[1]
    return (cx - w * factor / 2, cy - h * factor / 2, cx + w * factor / 2, cy + h * factor / 2)


def test_boxes_only_association_and_scale_cue() -> None:
    session = Session()
    near, far, steady = (
        (600.0, 400.0, 700.0, 480.0),
        (200.0, 380.0, 300.0, 450.0),
        (900.0, 390.0, 980.0, 450.0),
    )
    walker = (450.0, 350.0, 480.0, 430.0)
    ids: list[str] = []
    for k in range(5):
        entities = [
            ent(CAR, box=grown(near, 1.06**k)),
            ent(CAR, box=grown(far, 0.94**k)),
            ent(TRUCK, box=steady),
            # Moves 20 px a step, two thirds of its width: the predicted box keeps the overlap.
            ent(PED, box=(walker[0] + 20 * k, walker[1], walker[2] + 20 * k, walker[3])),
        ]
        result = session.step(0.1 * k, entities)
        if k == 0:
            ids = list(result.tracks)
            assert result.approaching_from_scale == (None, None, None, None)
        else:
            assert list(result.tracks) == ids
            assert result.approaching_from_scale[:3] == (True, False, None)
        assert result.velocities == (None, None, None, None)


def test_boxes_with_no_overlap_and_distant_centres_are_not_matched() -> None:
    session = Session()
    first = session.step(0.0, [ent(CAR, box=(0.0, 0.0, 50.0, 50.0))]).tracks[0]
    assert session.step(0.1, [ent(CAR, box=(400.0, 0.0, 450.0, 50.0))]).tracks[0] != first


def test_boxes_with_an_implausible_scale_jump_are_not_matched() -> None:
    session = Session()
    first = session.step(0.0, [ent(CAR, box=(90.0, 90.0, 110.0, 110.0))]).tracks[0]
    assert session.step(0.1, [ent(CAR, box=(50.0, 50.0, 150.0, 150.0))]).tracks[0] != first


def test_occluded_box_is_reidentified_at_its_predicted_place() -> None:
    session = Session()
    walker = (450.0, 350.0, 480.0, 430.0)

    def at(k: int) -> Entity:
        return ent(PED, box=(walker[0] + 20 * k, walker[1], walker[2] + 20 * k, walker[3]))

    first = session.step(0.0, [at(0)]).tracks[0]
    assert session.step(0.1, [at(1)]).tracks[0] == first
    session.step(0.2, [])
    session.step(0.3, [])
    # 60 px from where it was last seen: no overlap with the last box, but the extrapolated one fits.
    assert session.step(0.4, [at(4)]).tracks[0] == first


def test_region_only_entities_match_by_region_and_class() -> None:
    session = Session()
    first = session.step(0.0, [ent(PED, region=Region.FRONT_LEFT)]).tracks[0]
    assert session.step(0.1, [ent(PED, region=Region.FRONT_LEFT)]).tracks[0] == first
    assert session.step(0.2, [ent(PED, region=Region.RIGHT)]).tracks[0] != first


def test_caller_given_ids_are_honoured_and_never_reassigned() -> None:
    session = Session()
    session.step(0.0, [ent(PED, (10.0, 0.0), id="p7"), ent(CAR, (20.0, 3.0))])
    # "p7" jumps far away (the caller knows best); an untagged pedestrian where p7 was must not take its id.
    result = session.step(
        0.1, [ent(PED, (10.0, 0.0)), ent(PED, (40.0, -5.0), id="p7"), ent(CAR, (20.0, 3.0))]
    )
    assert result.tracks[1] == "p7"
    assert result.tracks[0] != "p7"
    assert result.velocities[1] == pytest.approx((300.0, -50.0))


def test_duplicate_and_colliding_ids_stay_unique() -> None:
    tracker = Tracker()
    entities = [
        ent(PED, (10.0, 0.0), id="x"),
        ent(PED, (12.0, 0.0), id="x"),
        ent(CAR, (30.0, 0.0), id="_0_2"),
    ]
    result = tracker.associate([*entities, ent(CAR, (40.0, 0.0))], 0.0, [], new_id=lambda i: f"_0_{i - 1}")
    assert result.tracks[0] == "x" and result.tracks[2] == "_0_2"
    assert len(set(result.tracks)) == 4


def test_class_gating() -> None:
    session = Session()
    ped = session.step(0.0, [ent(PED, (10.0, 0.0))]).tracks[0]
    # A car exactly where the pedestrian was never takes its id.
    car = session.step(0.1, [ent(CAR, (10.0, 0.05))]).tracks[0]
    assert car != ped
    # Vehicle subclasses may be mislabelled from one step to the next; a pedestrian may be seen as a cyclist.
    assert session.step(0.2, [ent(TRUCK, (10.0, 0.1))]).tracks[0] == car
    assert session.step(0.3, [ent(CYC, (10.0, 0.0)), ent(TRUCK, (10.0, 0.1))]).tracks == (ped, car)


def test_own_velocity_is_not_estimated_and_short_dt_gives_none() -> None:
    session = Session()
    session.step(0.0, [ent(PED, (10.0, 0.0)), ent(PED, (10.0, 5.0))])
    result = session.step(0.01, [ent(PED, (10.0, -0.01)), ent(PED, (10.0, 5.0), velocity=(0.0, -1.0))])
    assert result.velocities == (None, None)


def test_velocity_is_smoothed_with_the_previous_estimate() -> None:
    session = Session()
    session.step(0.0, [ent(PED, (10.0, 0.0))])
    session.step(0.5, [ent(PED, (10.0, -0.5))])
    v = session.step(1.0, [ent(PED, (10.0, -1.5))]).velocities[0]
    assert v is not None and -2.0 < v[1] < -1.0


def test_entity_velocity_predicts_a_track_without_one() -> None:
    # At 2 Hz a 12 m/s closing car moves 6 m a step: its reported velocity carries it into the gate.
    session = Session(Tracker(TrackerSettings(max_distance_m=2.0)))
    first = session.step(0.0, [ent(CAR, (30.0, 0.0), velocity=(-12.0, 0.0))]).tracks[0]
    assert session.step(0.5, [ent(CAR, (24.0, 0.0), velocity=(-12.0, 0.0))]).tracks[0] == first


def test_ego_speed_adds_a_static_world_hypothesis() -> None:
    def second_id(ego_speed: float | None) -> bool:
        session = Session()
        first = session.step(0.0, [ent(PED, (20.0, 4.0))], ego_speed).tracks[0]
        return session.step(0.5, [ent(PED, (12.5, 4.0))], ego_speed).tracks[0] == first

    assert second_id(15.0)
    assert not second_id(None)


def test_empty_inputs_do_not_call_scipy(monkeypatch: pytest.MonkeyPatch) -> None:
    def boom(*_: object) -> None:
        raise AssertionError("linear_sum_assignment called")

    monkeypatch.setattr(tracking, "linear_sum_assignment", boom)
    tracker = Tracker()
    history = [(0.0, (observed(ent(PED, (10.0, 0.0)), "p"),))]
    assert tracker.associate([], 0.1, history, new_id=str) == Association((), (), ())
    result = tracker.associate([ent(CAR, (5.0, 0.0))], 0.0, [], new_id=lambda i: f"n{i}")
    assert result == Association(("n0",), (None,), (None,))
    # Only stale tracks in the window: nothing to match against.
    stale = [*history, *((0.1 * k, ()) for k in range(1, 6))]
    assert tracker.associate([ent(PED, (10.0, 0.0))], 0.6, stale, new_id=lambda i: "q").tracks == ("q",)
    # Candidates exist but every pair is gated out: scipy is skipped too.
    assert tracker.associate([ent(CAR, (10.0, 0.0))], 0.1, history, new_id=lambda i: "c").tracks == ("c",)


geometry = st.one_of(
    st.builds(lambda x, y: {"position": (x, y)}, st.floats(-50, 50), st.floats(-20, 20)),
    st.builds(
        lambda x, y, w, h: {"box": (x, y, x + w, y + h)},
        st.floats(0, 1000),
        st.floats(0, 600),
        st.floats(0, 200),
        st.floats(0, 200),
    ),
    st.builds(lambda r: {"region": r}, st.sampled_from(list(Region))),
)
entities_st = st.lists(
    st.builds(
        lambda cls, geo, id: Entity(cls=cls, id=id, **geo),
        st.sampled_from(list(EntityClass)),
        geometry,
        st.one_of(st.none(), st.sampled_from(["a", "b", "_1_0", "_2_1"])),
    ),
    max_size=8,
)


@settings(max_examples=150, deadline=None)
@given(st.lists(entities_st, min_size=1, max_size=5), st.lists(st.floats(0.0, 0.5), min_size=5, max_size=5))
def test_tracks_are_unique_and_complete_per_step(steps: list[list[Entity]], gaps: list[float]) -> None:
    session = Session(window=4)
    t = 0.0
    for entities, gap in zip(steps, gaps, strict=False):
        t += gap
        result = session.step(t, entities)  # Session.step asserts length and uniqueness
        first_ids = {e.id: i for i, e in reversed(list(enumerate(entities))) if e.id is not None}
        for tid, i in first_ids.items():
            assert result.tracks[i] == tid


def test_cars_closing_at_an_unknown_speed_keep_their_order() -> None:
    # Ego at 25 m/s, 1 Hz, positions only: two cars in its lane 17 m apart, 7-8 m/s slower. A second later the
    # far car's "static in the world" prediction (63 - 25 = 38 m) is exactly where the near car now is; the
    # two end hypotheses alone swapped them. Any speed between the ego's and none keeps the order.
    frames = [
        [("near", ent(CAR, (46.0 - 8.0 * t, 4.0))), ("far", ent(CAR, (63.0 - 7.0 * t, 4.0)))]
        for t in range(4)
    ]
    for seed in range(4):
        ids, _ = run_scene(frames, 1.0, seed=seed, ego_speed=25.0)
        assert_stable(ids)


def _turning_scene(
    rate_hz: float, steps: int, speed: float, yaw_rate: float
) -> list[tuple[float, list[tuple[str, Entity]]]]:
    """Parked cars seen by an ego driving a circle (speed m/s, yaw_rate rad/s): per step, the time and the cars
    at their ego-frame positions (x forward, y left), positions only."""
    parked = {"a": (25.0, 6.0), "b": (35.0, -4.0), "c": (15.0, 12.0), "d": (45.0, 10.0)}
    radius = speed / yaw_rate
    frames = []
    for k in range(steps):
        t = k / rate_hz
        heading = yaw_rate * t
        ex, ey = radius * math.sin(heading), radius * (1.0 - math.cos(heading))
        c, s = math.cos(heading), math.sin(heading)
        cars = [
            (name, ent(CAR, (c * (x - ex) + s * (y - ey), -s * (x - ex) + c * (y - ey))))
            for name, (x, y) in parked.items()
        ]
        frames.append((t, cars))
    return frames


@pytest.mark.parametrize("rate_hz", [1.0, 10.0])
def test_yaw_rate_keeps_tracks_and_velocities_while_the_ego_turns(rate_hz: float) -> None:
    speed, yaw_rate = 10.0, 0.5
    frames = _turning_scene(rate_hz, 6, speed, yaw_rate)

    def run(with_yaw: bool) -> tuple[list[dict[str, str]], list[dict[str, tuple[float, float] | None]]]:
        tracker, history, turns = Tracker(), [], []
        ids, vels = [], []
        for k, (t, cars) in enumerate(frames):
            names, entities = shuffled(cars, random.Random(k))
            yaw = yaw_rate if with_yaw and k > 0 else None
            result = tracker.associate(
                entities,
                t,
                history,
                new_id=lambda i, k=k: f"_{k}_{i}",
                ego_speed=speed,
                ego_yaw_rate=yaw,
                history_turns=turns,
            )
            history.append((t, tuple(observed(e, tr) for e, tr in zip(entities, result.tracks, strict=True))))
            turns.append((speed, yaw) if yaw is not None else None)
            ids.append(dict(zip(names, result.tracks, strict=True)))
            vels.append(dict(zip(names, result.velocities, strict=True)))
        return ids, vels

    ids, vels = run(with_yaw=True)
    assert_stable(ids)
    # Parked cars move at the ego's speed backwards in its frame (the relative-velocity convention) and do
    # not cross its path: no phantom lateral motion from the frame turning.
    for frame in vels[1:]:
        for v in frame.values():
            assert v is not None
            assert v[0] == pytest.approx(-speed, abs=0.3)
            assert v[1] == pytest.approx(0.0, abs=0.3)
    # Without the yaw rate the turning frame shows up as motion at 10 Hz, and at 1 Hz as lost tracks.
    plain_ids, plain_vels = run(with_yaw=False)
    if rate_hz == 1.0:
        with pytest.raises(AssertionError):
            assert_stable(plain_ids)
    else:
        assert_stable(plain_ids)
        lateral = [abs(v[1]) for frame in plain_vels[1:] for v in frame.values() if v is not None]
        assert len(lateral) == 4 * (len(frames) - 1) and min(lateral) > 3.0


def test_ego_turn_moves_a_standing_point_as_a_circle_does() -> None:
    turn = tracking.EgoTurn(speed=10.0, yaw_rate=0.5)
    # After a quarter circle (pi s at 0.5 rad/s, radius 20 m) the circle's centre (0, 20) is 20 m to the left
    # (the centre stays to the left of an ego turning left), and a point where the ego started is behind-left.
    cx, cy = turn.point(0.0, 20.0, math.pi)
    assert (cx, cy) == (pytest.approx(0.0, abs=1e-9), pytest.approx(20.0, abs=1e-9))
    sx, sy = turn.point(0.0, 0.0, math.pi)
    assert (sx, sy) == (pytest.approx(-20.0, abs=1e-9), pytest.approx(20.0, abs=1e-9))
    # A ground velocity along the old heading points to the right after turning left a quarter.
    vx, vy = turn.vector(1.0, 0.0, math.pi)
    assert (vx, vy) == (pytest.approx(0.0, abs=1e-9), pytest.approx(-1.0, abs=1e-9))
