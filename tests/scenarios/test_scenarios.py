"""Scenario step files replayed through the guard, at n=4 (GuardAD) and n=1 (first-order checking)."""

from __future__ import annotations

import io
import json
import subprocess
import sys
from pathlib import Path

import pytest

from clients.cli import replay
from services.core import action_space
from services.core.domain import Action
from services.gateway.core import GatewayCore
from services.gateway.settings import GatewaySettings
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore

HERE = Path(__file__).parent
ALLOWED = {c.name: c.allowed_mask for c in SafetyLogic.from_settings(LogicSettings()).rules.constraints}

# Per scenario: seq -> constraints violated (empty: the proposed action is kept), for n=4 and for n=1.
EXPECTED: dict[str, dict[int, dict[int, set[str]]]] = {
    "red_light": {
        4: {1: {"stop_for_red"}, 2: {"stop_for_red"}, 3: {"stop_for_red"}},
        1: {1: {"stop_for_red"}, 2: {"stop_for_red"}, 3: {"stop_for_red"}},
    },
    "green_clear": {4: {i: set() for i in range(1, 6)}, 1: {i: set() for i in range(1, 6)}},
    "pedestrian_approaching": {
        # A pedestrian standing at the kerb, approached by the ego: no hazard. It does not move towards the path
        # (the soft "do not speed up" needs that since issue #13; it was a hard yield before the path cues and
        # a soft one on the ego's approach alone, a false reaction), and it is laterally clear of the RSS
        # distance.
        4: {i: set() for i in range(1, 6)},
        1: {i: set() for i in range(1, 6)},
    },
    "pedestrian_occluded": {
        # Crossing in view for 3 steps, hidden for steps 4 and 5: only the window remembers it. The pedestrian
        # entering the path is also an RSS obstacle: speeding up would leave less than the RSS safe distance;
        # at 13 and 11 m the ego (4 m/s) may keep its speed for the step and still stop before the meeting, so
        # it is yielded to from step 3 (9 m ahead), where keeping speed would not be safe; the two-step trend
        # towards the path adds the soft "do not speed up" at step 2. What its gap forbade still holds the first
        # step it is hidden.
        4: {
            1: {"rss_no_accelerate"},
            2: {"rss_no_accelerate", "slow_for_vru"},
            3: {"yield_to_vru", "rss_no_accelerate", "rss_brake"},
            4: {"yield_to_vru", "rss_no_accelerate", "rss_brake"},
            5: {"yield_to_vru"},
        },
        1: {
            1: {"rss_no_accelerate"},
            2: {"rss_no_accelerate"},
            3: {"yield_to_vru", "rss_no_accelerate", "rss_brake"},
            4: set(),
            5: set(),
        },
    },
    "occupied_left_lane": {
        4: {1: set(), 2: {"no_lane_change_left"}, 3: {"no_lane_change_left"}, 4: set()},
        1: {1: set(), 2: {"no_lane_change_left"}, 3: {"no_lane_change_left"}, 4: set()},
    },
    "cyclist_away": {4: {i: set() for i in range(1, 6)}, 1: {i: set() for i in range(1, 6)}},
}


def _replay(name: str, order: int) -> list[dict[str, object]]:
    guard = GatewayCore(
        LogicCore(SafetyLogic.from_settings(LogicSettings(order=order)), MemoryWindowStore()),
        settings=GatewaySettings(auth_disabled=True),
    )
    out = io.StringIO()
    with open(HERE / f"{name}.jsonl", encoding="utf-8") as fh:
        assert replay(fh, out, guard) == 0
    return [json.loads(line) for line in out.getvalue().splitlines()]


@pytest.mark.parametrize("order", [4, 1])
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_scenario(name: str, order: int) -> None:
    decisions = _replay(name, order)
    expected = EXPECTED[name][order]
    assert [d["seq"] for d in decisions] == sorted(expected)
    for d in decisions:
        violated = {v["constraint"] for v in d["violated"]}  # type: ignore[attr-defined]
        assert violated == expected[d["seq"]], (name, order, d["seq"], d["violated"])
        assert d["violation"] is bool(violated)
        if violated:
            # The safe fallback satisfies what was violated, and says why in the prompt.
            assert d["strategy"] == "conservative" and d["revised"] is True
            assert d["prompt"] and "Only actions that" in d["prompt"]  # type: ignore[operator]
            final = Action(lateral=d["action"]["lateral"], longitudinal=d["action"]["longitudinal"])  # type: ignore[index]
            for name in violated:
                assert action_space.allows(ALLOWED[name], final), (name, order, d["seq"], final)
        else:
            assert d["action"] == d["base_action"] and d["strategy"] == "none" and d["prompt"] is None


def test_occluded_pedestrian_reasons_name_the_history() -> None:
    decisions = _replay("pedestrian_occluded", 4)
    (v,) = [v for v in decisions[4]["violated"] if v["constraint"] == "yield_to_vru"]  # type: ignore[attr-defined]
    assert v["hard"] and v["probability"] >= 0.5
    assert any("!Seen(ped7)" in b and "Conflict@-" in b for b in v["because"]), v["because"]
    # The RSS constraint the pedestrian's gap put in force is remembered, the first hidden step, the same way.
    (brake,) = [v for v in decisions[3]["violated"] if v["constraint"] == "rss_brake"]  # type: ignore[attr-defined]
    assert brake["hard"] and brake["probability"] >= 0.5
    assert any("!Seen(ped7)" in b and "Object_Unsafe_Keep@-1" in b for b in brake["because"]), brake[
        "because"
    ]


def test_red_light_prompt_is_the_template() -> None:
    first = _replay("red_light", 4)[0]
    assert first["prompt"] == "Red light detected. Only actions that stop or decelerate are allowed."
    # Stop or decelerate are allowed: the fallback takes the one closest to the proposed "accelerate".
    assert first["action"]["longitudinal"] == "decelerate"  # type: ignore[index]


def test_cli_replay_reports_bad_lines_and_continues(tmp_path: Path) -> None:
    good = (HERE / "red_light.jsonl").read_text().splitlines()
    older = good[0].replace('"seq": 1', '"seq": 0')
    changed = good[1].replace('"red"}', '"green"}')
    lines = [good[0], "{not json", '{"session_id": "red", "seq": 2}', good[1], good[1], changed, older, ""]
    path = tmp_path / "mixed.jsonl"
    path.write_text("\n".join(lines) + "\n")
    proc = subprocess.run(
        [sys.executable, "-m", "clients.cli", "replay", str(path)], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 1
    out = [json.loads(line) for line in proc.stdout.splitlines()]
    assert len(out) == 7
    assert out[0]["seq"] == 1 and out[3]["seq"] == 2
    assert out[1] == {"line": 2, "error": "invalid step", "detail": out[1]["detail"]}
    assert "timestamp: Field required" in out[2]["detail"] and out[2]["line"] == 3
    for volatile in ("latency_ms", "trace_id"):
        out[3].pop(volatile), out[4].pop(volatile)
    assert out[4] == out[3]  # an identical retry of seq 2 gets the same decision
    assert out[5]["line"] == 6 and out[5]["error"] == "Conflict" and "different step" in out[5]["detail"]
    assert out[6]["line"] == 7 and out[6]["error"] == "Conflict" and "older" in out[6]["detail"]


def test_cli_replay_clean_file_exits_zero() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "clients.cli", "replay", str(HERE / "green_clear.jsonl")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stdout.splitlines()) == 5
