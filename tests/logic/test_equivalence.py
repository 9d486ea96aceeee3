"""The logic decides exactly as recorded: every cue, constraint and 'because' text, every marginal to within a
few units in the last place (``MARGINAL_ULPS``: numpy's ``exp`` takes a SIMD path of the CPU's kind, AVX-512 or
AVX2, and the two differ in the last bit now and then; on one machine the marginals are bit for bit).

``tests/logic/fixtures/equivalence.json`` holds steps of highway-env sessions and of hand-made variants (no ids,
no velocities, a curved path, a junction, a horizon, boxes only, no ego speed), the rules and settings they were
decided with, and what the logic decided before its hot path was compiled and reworked (written by
``python -m bench.logic_equivalence fixture``; the full harness in bench/logic_equivalence.py runs tens of
thousands of steps). Both builds are held to it: the modules as imported here (compiled where the extension is
built) and their pure-Python source, in a process of its own. Re-recorded twice since, on purpose: the tracker's
"unknown speed" hypothesis (ninth session) changed one step of each positions-only ("-novel") session, its tracks
or marginals only; a vehicle farther from the ego's route than a neighbouring lane judged as crossing traffic
(eleventh session) changed the cues of four steps of sessions with a route, one 'because' text, one step's
support and the last bit of one marginal. Neither changed an action or a violated constraint.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from bench.logic_equivalence import first_difference, flat, record_sessions
from services.logic.native import compiled_modules

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = Path(__file__).parent / "fixtures" / "equivalence.json"

_PURE = """
import json, sys
from services.logic.native import use_pure_python, compiled_modules
use_pure_python()
from bench.logic_equivalence import flat, record_sessions
fixture = json.load(open(sys.argv[1], encoding="utf-8"))
got = flat(record_sessions(fixture["sessions"], fixture["rules"], "equivalence.mln", fixture["settings"]))
json.dump({"compiled": compiled_modules(), "got": got}, sys.stdout)
"""


@pytest.fixture(scope="module")
def fixture() -> dict[str, Any]:
    data: dict[str, Any] = json.loads(FIXTURE.read_text(encoding="utf-8"))
    return data


MARGINAL_ULPS = 4
"""How far (units in the last place) a recorded float may be from the one computed here, on another CPU."""


def _differences(expected: list[dict[str, Any]], got: list[dict[str, Any]]) -> list[str]:
    assert len(got) == len(expected)
    out = []
    for e, g in zip(expected, got, strict=True):
        d = first_difference(e, g, f"{e['session']}/{e['config']}/seq {e['seq']}", ulps=MARGINAL_ULPS)
        if d is not None:
            out.append(d)
    return out


def test_the_fixture_covers_what_it_should(fixture: dict[str, Any]) -> None:
    expected = fixture["expected"]
    names = {s["name"].split("-")[0] for s in fixture["sessions"]}
    assert {"highway", "merge", "roundabout", "intersection", "bench"} <= names
    assert {e["config"] for e in expected} == {"n4", "n1", "n4-nophysics"}
    # Violations and physics explanations occur, so their texts and numbers are held to it too.
    assert any(e["decision"]["violation"] for e in expected)
    assert any(e["decision"]["violated"] and e["decision"]["violated"][0]["because"] for e in expected)
    assert any(key.startswith("numbers:") for e in expected for key in e["explained"])


def test_decisions_as_recorded(fixture: dict[str, Any]) -> None:
    got = flat(record_sessions(fixture["sessions"], fixture["rules"], "equivalence.mln", fixture["settings"]))
    assert _differences(fixture["expected"], got) == []


def test_the_pure_python_source_decides_as_recorded(fixture: dict[str, Any]) -> None:
    if not any(compiled_modules().values()):
        pytest.skip("the extension is not built: the test above ran the pure-Python modules")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    done = subprocess.run(
        [sys.executable, "-c", _PURE, str(FIXTURE)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-4000:]
    result = json.loads(done.stdout)
    assert not any(result["compiled"].values())
    assert _differences(fixture["expected"], result["got"]) == []
    # On one machine the two builds agree bit for bit.
    compiled = flat(
        record_sessions(fixture["sessions"], fixture["rules"], "equivalence.mln", fixture["settings"])
    )
    assert first_difference(compiled, result["got"]) is None


def test_a_changed_result_is_caught(fixture: dict[str, Any]) -> None:
    """A marginal off by more than the tolerance is a difference; compared bit for bit, one ulp is."""
    got = flat(
        record_sessions(fixture["sessions"][:1], fixture["rules"], "equivalence.mln", fixture["settings"])
    )
    expected = [e for e in fixture["expected"] if e["session"] == fixture["sessions"][0]["name"]]
    assert _differences(expected, got) == []
    marginal = float.fromhex(got[0]["marginals"][0])
    one_ulp = [{**got[0], "marginals": [float.hex(marginal + math.ulp(marginal)), *got[0]["marginals"][1:]]}]
    one_ulp += got[1:]
    assert _differences(expected, one_ulp) == []
    assert first_difference(got, one_ulp) is not None
    beyond = float.hex(marginal + (MARGINAL_ULPS + 1) * math.ulp(marginal))
    got[0]["marginals"][0] = beyond
    assert len(_differences(expected, got)) == 1
