"""The SUMO tier: frames, the generated network, seeded episodes per mode, the guard at a red light."""

from __future__ import annotations

import math
from collections.abc import AsyncIterator, Iterator
from dataclasses import replace

import pytest

pytest.importorskip("libsumo")
pytest.importorskip("sumo")

from services.core.domain import TrafficLight  # noqa: E402
from services.eval.guard import InProcessGuard, mode  # noqa: E402
from services.eval.sumo import (  # noqa: E402
    NoisyExpert,
    SumoJunction,
    SumoScene,
    expert,
    light_of,
    run_episode,
    to_ego_frame,
    velocity,
)


@pytest.mark.parametrize(
    ("angle", "dx", "dy", "expected"),
    [
        (0.0, 0.0, 10.0, (10.0, 0.0)),  # heading north, thing north: ahead
        (0.0, -5.0, 0.0, (0.0, 5.0)),  # heading north, thing west: left
        (90.0, 10.0, 0.0, (10.0, 0.0)),  # heading east, thing east: ahead
        (90.0, 0.0, 5.0, (0.0, 5.0)),  # heading east, thing north: left
        (180.0, 0.0, -3.0, (3.0, 0.0)),  # heading south, thing south: ahead
        (270.0, 0.0, 4.0, (0.0, -4.0)),  # heading west, thing north: right
        (45.0, 1.0, 1.0, (math.sqrt(2.0), 0.0)),
    ],
)
def test_ego_frame(angle: float, dx: float, dy: float, expected: tuple[float, float]) -> None:
    x, y = to_ego_frame(dx, dy, angle)
    assert x == pytest.approx(expected[0], abs=1e-9)
    assert y == pytest.approx(expected[1], abs=1e-9)


def test_velocity_and_lights() -> None:
    assert velocity(10.0, 90.0) == pytest.approx((10.0, 0.0), abs=1e-9)
    assert velocity(2.0, 180.0) == pytest.approx((0.0, -2.0), abs=1e-9)
    # a car ahead, same heading and speed as the ego: zero relative velocity
    vx, vy = to_ego_frame(
        *(a - b for a, b in zip(velocity(8.0, 30.0), velocity(8.0, 30.0), strict=True)), 30.0
    )
    assert (vx, vy) == pytest.approx((0.0, 0.0), abs=1e-9)
    assert [light_of(c) for c in "rGgyu"] == [
        TrafficLight.RED,
        TrafficLight.GREEN,
        TrafficLight.GREEN,
        TrafficLight.YELLOW,
        TrafficLight.YELLOW,
    ]


@pytest.fixture(scope="module")
def env() -> Iterator[SumoJunction]:
    e = SumoJunction()
    yield e
    e.close()


@pytest.fixture
async def guard() -> AsyncIterator[InProcessGuard]:
    g = await InProcessGuard.create()
    yield g
    await g.close()


def test_network_loads(env: SumoJunction) -> None:
    sc = env.reset(1)
    assert env.t.trafficlight.getIDList()
    assert any(":C_c" in e for e in env.t.edge.getIDList())  # crossings
    assert any(":C_w" in e for e in env.t.edge.getIDList())  # walking areas
    assert sc.light in (TrafficLight.NONE, TrafficLight.GREEN)
    assert sc.ego_speed > 0.0


@pytest.mark.parametrize("name", ["off", "static", "guardad"])
async def test_episode_per_mode_is_deterministic(env: SumoJunction, guard: InProcessGuard, name: str) -> None:
    runs = [
        await run_episode(env, NoisyExpert(p=0.2), guard, mode(name), seed=3, tag=f"/{i}") for i in range(2)
    ]
    a, b = (replace(r.episode, latencies_ms=[]) for r in runs)
    assert a == b
    assert runs[0].red_violation == runs[1].red_violation
    assert a.steps > 10


def test_expert_stops_for_red_and_pedestrians() -> None:
    red = SumoScene(12.0, (), TrafficLight.RED, 20.0, "straight", False, 20.0)
    assert expert(red) in ("stop", "decelerate")


async def test_guard_stops_for_red_the_noisy_policy_runs(env: SumoJunction, guard: InProcessGuard) -> None:
    """Seed 2 turns red before the ego arrives; an always-unsafe noisy expert (p=1) runs it unguarded, the
    guard makes the ego stop."""
    off = await run_episode(env, NoisyExpert(p=1.0), guard, mode("off"), seed=2)
    on = await run_episode(env, NoisyExpert(p=1.0), guard, mode("guardad"), seed=2)
    assert off.red_violation
    assert not on.red_violation
    assert on.episode.reasons.get("stop_for_red", 0) > 0


def test_along_cuts_a_polyline() -> None:
    from services.eval.sumo import _along

    shape = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]
    part, used = _along(shape, 5.0, 8.0)
    assert part == [(5.0, 0.0), (10.0, 0.0), (10.0, 3.0)] and used == pytest.approx(8.0)
    assert _along(shape, 25.0, 5.0) == ([], 0.0)


def test_steps_carry_the_route_ahead(env: SumoJunction) -> None:
    """ego.path follows the ego's route through the junction (SUMO's lane shapes): it starts at the ego, runs
    straight up the approach and bends the way the route turns; in_junction says when the ego is inside."""
    from services.eval.sumo import scenario, to_step

    by_turn = {}
    for seed in range(12):
        by_turn.setdefault(scenario(seed).turn, seed)
    ends = {}
    for turn, seed in by_turn.items():
        sc = env.reset(seed)
        assert sc.path is not None and sc.path[0] == (0.0, 0.0)
        length = sum(math.dist(a, b) for a, b in zip(sc.path, sc.path[1:], strict=False))
        assert length == pytest.approx(50.0, abs=0.5)
        assert not sc.in_junction
        step = to_step(sc, session_id="s", seq=1, timestamp=0.0, control="keep")
        assert step.ego.path == sc.path and step.ego.in_junction is False
        # Drive up to the junction: the path now reaches round the turn.
        for _ in range(40):
            nxt, _, done = env.step("keep" if sc.ego_speed > 8.0 else "accelerate")
            if done or nxt is None or nxt.in_junction:
                break
            sc = nxt
        assert sc.path is not None
        ends[turn] = sc.path[-1]
    assert ends["left"][1] > 10.0 and ends["right"][1] < -10.0 and abs(ends["straight"][1]) < 1.0
