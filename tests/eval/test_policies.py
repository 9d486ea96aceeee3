"""The rule expert's decisions, the noise, and the LLM driver's text rendering and answer parsing."""

from __future__ import annotations

from services.eval.adapters import Other, Scene
from services.eval.policies import NoisyExpert, expert_action, make_policy, parse_meta, render, unsafe_actions


def _scene(*others: Other, speed: float = 25.0, lane: int = 1) -> Scene:
    return Scene(ego_speed=speed, others=others, lane=lane, lanes=3)


def test_expert_keeps_gap_and_overtakes_only_into_free_lanes() -> None:
    slow_lead = Other(20.0, 0.0, -5.0, 0.0)
    assert expert_action(_scene(slow_lead)) == "LANE_LEFT"  # left lane free
    left_busy = Other(0.0, 4.0, 0.0, 0.0)
    assert expert_action(_scene(slow_lead, left_busy)) == "LANE_RIGHT"
    right_busy = Other(2.0, -4.0, 0.0, 0.0)
    assert expert_action(_scene(slow_lead, left_busy, right_busy)) == "SLOWER"
    assert expert_action(_scene()) == "FASTER"  # open road
    assert expert_action(_scene(slow_lead, lane=0, speed=25.0)) == "LANE_RIGHT"  # no lane to the left


def test_unsafe_actions() -> None:
    scene = _scene(Other(15.0, 0.0, 0.0, 0.0), Other(1.0, 4.0, 0.0, 0.0))
    assert set(unsafe_actions(scene)) == {"FASTER", "LANE_LEFT"}


def test_noise_is_seeded_and_replaces_with_unsafe_actions() -> None:
    scene = _scene(Other(15.0, 0.0, 0.0, 0.0), Other(1.0, 4.0, 0.0, 0.0))
    runs = []
    for _ in range(2):
        policy = NoisyExpert(p=0.5)
        policy.reset(3)
        runs.append([policy.act(scene) for _ in range(40)])
    assert runs[0] == runs[1]
    unsafe = [p for p in runs[0] if p.unsafe]
    assert 5 < len(unsafe) < 35 and all(p.meta in ("FASTER", "LANE_LEFT") for p in unsafe)
    safe = NoisyExpert(p=0.0)
    safe.reset(3)
    assert not any(safe.act(scene).unsafe for _ in range(40))
    assert safe.name == "expert_p0"


def test_llm_rendering_and_parsing() -> None:
    text = render(_scene(Other(20.0, 0.0, -5.0, 0.0), Other(-8.0, 4.0, 3.0, 0.0)))
    assert "Ego speed 25 m/s." in text and "lane 2 of 3" in text
    assert "Car 20 m ahead, same lane, closing in." in text
    assert "Car 8 m behind, 1 lane(s) to the left, closing in." in text
    assert parse_meta("Change lane left.") == "LANE_LEFT"
    assert parse_meta("I would slow down") == "SLOWER"
    assert parse_meta("Speed up") == "FASTER"
    assert parse_meta("keep speed") == "IDLE"
    assert parse_meta("banana") is None
    assert make_policy("expert:0.2").name == "expert_p0.2"
