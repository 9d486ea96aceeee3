"""The guardad CLI's check and replay, in process and against a real server (through the client), and rules
check."""

from __future__ import annotations

import asyncio
import hashlib
import json
import sys
from pathlib import Path

import pytest

from services.core.errors import RuleError
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.settings import DEFAULT_RULES, LogicSettings
from tests.gateway.conftest import KEYS

STEP = {
    "session_id": "cli",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"text": "speed up"},
    "environment": {"traffic_light": "red"},
}


async def _run(*argv: str, stdin: bytes | None = None) -> tuple[int, str, str]:
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "clients.cli",
        *argv,
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    out, err = await asyncio.wait_for(proc.communicate(stdin), timeout=60)
    assert proc.returncode is not None
    return proc.returncode, out.decode(), err.decode()


async def test_check_in_process_and_against_a_server(live_server: str, tmp_path: Path) -> None:
    path = tmp_path / "step.json"
    path.write_text(json.dumps(STEP))
    rc, out, _ = await _run("check", str(path))
    assert rc == 0 and json.loads(out)["action"]["longitudinal"] == "decelerate"  # red: closest to "speed up"
    rc, out, _ = await _run(
        "check", "-", "--url", live_server, "--api-key", KEYS["acme"], stdin=json.dumps(STEP).encode()
    )
    assert rc == 0 and json.loads(out)["violated"][0]["constraint"] == "stop_for_red"
    rc, _, err = await _run("check", str(path), "--url", live_server, "--api-key", "wrong")
    assert rc == 1 and "Forbidden" in err
    rc, _, err = await _run("check", "-", stdin=b"{nope")
    assert rc == 2 and "not JSON" in err


async def test_check_with_a_frame_runs_perception_in_process(tmp_path: Path) -> None:
    # The guard `guardad serve` builds: a frame is detected in process (the default model, from the registry),
    # not answered "this gateway runs no perception".
    from services.perception.models import ModelFetchError, ensure_centernet
    from services.perception.samples import SampleUnavailable, sample_image

    try:
        ensure_centernet()
        photo = sample_image("bus.jpg")
    except (ModelFetchError, SampleUnavailable) as exc:
        pytest.skip(f"the default model or the sample photo is unavailable: {exc}")
    path = tmp_path / "step.json"
    path.write_text(json.dumps(STEP))
    rc, out, err = await _run("check", str(path), "--frame", str(photo))
    assert rc == 0, err
    decision = json.loads(out)
    assert "perception" in decision["latency_ms"]
    assert decision["violated"][0]["constraint"] == "stop_for_red"  # the step's own light still governs
    # A broken frame reaches the decoder, which says what is wrong with it.
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(photo.read_bytes()[:200])
    rc, _, err = await _run("check", str(path), "--frame", str(broken))
    assert rc == 1 and "InvalidInput" in err and "JPEG" in err, err


async def test_replay_against_a_server(live_server: str, tmp_path: Path) -> None:
    path = tmp_path / "steps.jsonl"
    lines = [json.dumps({**STEP, "session_id": "r", "seq": i}) for i in (1, 2)] + [
        "{bad",
        json.dumps({**STEP, "session_id": "r", "seq": 1, "action": {"text": "stop"}}),
    ]
    path.write_text("\n".join(lines) + "\n")
    rc, out, _ = await _run("replay", str(path), "--url", live_server, "--api-key", KEYS["rival"])
    results = [json.loads(line) for line in out.splitlines()]
    assert rc == 1 and [r.get("seq") for r in results[:2]] == [1, 2]
    assert results[2]["line"] == 3 and results[3]["error"] == "Conflict"


async def test_rules_check_validates_offline_with_the_servers_errors(tmp_path: Path) -> None:
    rc, out, _ = await _run("rules", "check", str(DEFAULT_RULES))
    version = hashlib.sha256(DEFAULT_RULES.read_bytes()).hexdigest()[:16]
    assert rc == 0 and out.strip() == (
        f"{DEFAULT_RULES}: ok, rules_version {version}: 20 constraints (15 hard), 49 formulas"
    )
    rc, out, _ = await _run("rules", "check", "--json", str(DEFAULT_RULES))
    listed = SafetyLogic.from_settings(LogicSettings()).describe()
    assert rc == 0 and json.loads(out) == listed.model_dump(mode="json")  # as GET /v1/rules lists it

    bad = tmp_path / "bad.mln"
    bad.write_text(DEFAULT_RULES.read_text(encoding="utf-8") + "\nSolid_Red_Lite => stop_for_red.\n")
    rc, out, err = await _run("rules", "check", str(bad))
    with pytest.raises(RuleError) as server:  # what the server raises, at start or on a reload
        LogicCore.from_settings(LogicSettings(rules_path=bad))
    assert rc == 1 and out == "" and err.strip() == f"guardad: RuleError: {server.value.message}"
    assert f"{bad}:" in err and "unknown predicate 'Solid_Red_Lite'" in err
    rc, _, err = await _run("rules", "check", str(tmp_path / "missing.mln"))
    assert rc == 1 and "cannot read the rule file" in err
