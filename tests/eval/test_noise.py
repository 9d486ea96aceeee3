"""The perception-noise model: measured rates match the settings, bursts are longer than independent misses,
and a seed fixes the output."""

from __future__ import annotations

import math
import statistics

import pytest

from services.core.domain import (
    ActionInput,
    Entity,
    EntityClass,
    Environment,
    Lateral,
    Longitudinal,
    Step,
    TrafficLight,
)
from services.eval.noise import NOISE_LEVELS, NoiseConfig, PerceptionNoise

STEPS = 20_000


def _step(seq: int, *, light: TrafficLight = TrafficLight.NONE, ids: bool = True) -> Step:
    return Step(
        session_id="noise",
        seq=seq,
        timestamp=seq * 0.1,
        action=ActionInput(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.KEEP),
        entities=(
            Entity(
                id="a" if ids else None,
                cls=EntityClass.PEDESTRIAN,
                position=(10.0, 1.0),
                velocity=(-1.0, 0.5),
            ),
            Entity(id="b" if ids else None, cls=EntityClass.CAR, position=(30.0, 0.0), velocity=(-5.0, 0.0)),
        ),
        environment=Environment(traffic_light=light),
    )


def _presence(config: NoiseConfig, seed: int = 1, *, ids: bool = True) -> list[bool]:
    """Whether entity 'a' (the first) came through, step by step."""
    noise = PerceptionNoise(config, seed)
    out = []
    for seq in range(STEPS):
        step = noise.apply(_step(seq, ids=ids))
        out.append(any(e.cls != EntityClass.CAR for e in step.entities))
    return out


def _bursts(present: list[bool]) -> list[int]:
    runs, run = [], 0
    for seen in present:
        if not seen:
            run += 1
        elif run:
            runs.append(run)
            run = 0
    return runs


def test_none_is_the_identity() -> None:
    noise = PerceptionNoise(NOISE_LEVELS["none"], seed=3)
    step = _step(1, light=TrafficLight.RED)
    assert noise.apply(step) == step


@pytest.mark.parametrize("level", ["miss20", "miss20burst"])
def test_miss_rate_is_the_stationary_rate(level: str) -> None:
    present = _presence(NOISE_LEVELS[level])
    miss = 1.0 - sum(present) / len(present)
    # Bursts correlate consecutive steps, so the tolerance is wider than a binomial one: still well under 0.05.
    assert miss == pytest.approx(0.2, abs=0.02)


def test_bursts_are_longer_than_independent_misses() -> None:
    independent = statistics.mean(_bursts(_presence(NOISE_LEVELS["miss20"])))
    bursty = statistics.mean(_bursts(_presence(NOISE_LEVELS["miss20burst"])))
    assert independent == pytest.approx(1.0 / (1.0 - 0.2), rel=0.08)  # geometric runs: 1.25 steps
    assert bursty == pytest.approx(3.0, rel=0.1)
    assert bursty > 2.0 * independent


def test_entities_without_id_are_keyed_by_index() -> None:
    with_ids = _presence(NOISE_LEVELS["miss20burst"], seed=5)
    without = _presence(NOISE_LEVELS["miss20burst"], seed=5, ids=False)
    assert with_ids == without  # the same draws, whatever the key is called
    assert statistics.mean(_bursts(without)) == pytest.approx(3.0, rel=0.1)


def test_position_and_velocity_noise_have_the_set_sigma() -> None:
    config = NoiseConfig("gauss", position_sigma_m=0.3, velocity_sigma_mps=0.5)
    noise = PerceptionNoise(config, seed=2)
    dx, dvy = [], []
    for seq in range(STEPS // 4):
        entity = noise.apply(_step(seq)).entities[0]
        assert entity.position is not None and entity.velocity is not None
        dx.append(entity.position[0] - 10.0)
        dvy.append(entity.velocity[1] - 0.5)
    assert statistics.mean(dx) == pytest.approx(0.0, abs=0.02)
    assert statistics.pstdev(dx) == pytest.approx(0.3, rel=0.05)
    assert statistics.pstdev(dvy) == pytest.approx(0.5, rel=0.05)


def test_class_confusion_swaps_pedestrians_and_cyclists_only() -> None:
    noise = PerceptionNoise(NoiseConfig("confuse", class_confusion=0.1), seed=4)
    swapped = 0
    for seq in range(STEPS // 2):
        first, second = noise.apply(_step(seq)).entities
        swapped += first.cls == EntityClass.CYCLIST
        assert second.cls == EntityClass.CAR
    assert swapped / (STEPS // 2) == pytest.approx(0.1, abs=0.01)


def test_light_flicker_and_misread_rates() -> None:
    noise = PerceptionNoise(NoiseConfig("lights", light_flicker=0.1, light_misread=0.05), seed=6)
    lights = [
        noise.apply(_step(seq, light=TrafficLight.RED)).environment.traffic_light for seq in range(STEPS)
    ]
    flicker = lights.count(TrafficLight.NONE) / STEPS
    misread = sum(light in (TrafficLight.GREEN, TrafficLight.YELLOW) for light in lights) / STEPS
    assert flicker == pytest.approx(0.1, abs=0.01)
    assert misread == pytest.approx(0.9 * 0.05, abs=0.008)  # misread only when it did not flicker
    # No light stays no light.
    assert noise.apply(_step(0)).environment.traffic_light == TrafficLight.NONE


def test_a_seed_fixes_the_output() -> None:
    level = NOISE_LEVELS["degraded"]

    def run(seed: int) -> list[Step]:
        noise = PerceptionNoise(level, seed)
        return [noise.apply(_step(seq, light=TrafficLight.GREEN)) for seq in range(200)]

    assert run(7) == run(7)
    assert run(7) != run(8)


def test_invalid_settings_are_rejected() -> None:
    with pytest.raises(ValueError, match="probability"):
        NoiseConfig("bad", miss_rate=1.5)
    with pytest.raises(ValueError, match="shorter than independent"):
        NoiseConfig("bad", miss_rate=0.5, burst_steps=1.5)
    with pytest.raises(ValueError, match="at least 1"):
        NoiseConfig("bad", burst_steps=0.5)
    assert math.isclose(NOISE_LEVELS["miss20burst"].p_missed_to_seen, 1 / 3)


def test_positions_levels_drop_velocities_and_say_whether_the_yaw_rate_goes() -> None:
    for name, yaw_rate in (("positions", True), ("positions-noyaw", False)):
        level = NOISE_LEVELS[name]
        step = PerceptionNoise(level, 1).apply(_step(1))
        assert [e.position for e in step.entities] == [e.position for e in _step(1).entities]
        assert all(e.velocity is None for e in step.entities)
        assert level.yaw_rate is yaw_rate
