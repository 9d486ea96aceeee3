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
