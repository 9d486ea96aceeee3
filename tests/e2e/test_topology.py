"""The real topology as separate processes (`make up`): Redis, perception, logic, revision and the gateway on
free local ports, driven with the Python client over REST and gRPC."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from guardad_client import GuardClient
from services.core.errors import NotReady

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "topology.py"


def _free_block(size: int) -> int:
    """A base port with ``size`` consecutive free ports above it."""
    for _ in range(50):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = int(s.getsockname()[1])
        if base + size > 65000:
            continue
        free = True
        for port in range(base, base + size):
            with socket.socket() as probe:
                try:
                    probe.bind(("127.0.0.1", port))
                except OSError:
                    free = False
                    break
        if free:
            return base
    raise RuntimeError("no free port block")


@pytest.fixture(scope="module")
def topology(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, object]]:
    run_dir = tmp_path_factory.mktemp("topology")
    base = _free_block(10)
    env = {k: v for k, v in os.environ.items() if not k.startswith("GUARDAD_")}
    env["GUARDAD_GATEWAY_API_KEYS"] = "e2e-key=fleet"
    argv = [sys.executable, str(SCRIPT), "up", "--run-dir", str(run_dir), "--base-port", str(base)]
    argv += ["--gateway-port", str(base + 8), "--gateway-grpc-port", str(base + 9), "--timeout", "90"]
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=120)
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in run_dir.glob("*.log"))
    assert proc.returncode == 0, proc.stderr + logs
    state = json.loads(proc.stdout.strip().splitlines()[-1])
    state["run_dir"] = str(run_dir)
    try:
        yield state
    finally:
        subprocess.run([sys.executable, str(SCRIPT), "down", "--run-dir", str(run_dir)], timeout=60)


def _step(seq: int, session: str, **fields: object) -> dict[str, object]:
    return {
        "session_id": session,
        "seq": seq,
        "timestamp": seq * 0.5,
        "action": {"text": "speed up"},
        **fields,
    }


def _jpeg() -> bytes:
    from services.perception.samples import SampleUnavailable, sample_image

    try:
        return sample_image("bus.jpg").read_bytes()
    except SampleUnavailable as exc:
        pytest.skip(f"the bus.jpg sample photo is unavailable (registry unreachable?): {exc}")


def test_rest_and_grpc_through_separate_processes(topology: dict[str, object]) -> None:
    gw = topology["gateway"]
    assert isinstance(gw, dict)
    with GuardClient(gw["http"], api_key="e2e-key") as rest:
        red = rest.check(_step(1, "e2e", environment={"traffic_light": "red"}))
        # stop_for_red allows stop or decelerate: the fallback is the one closest to "speed up"
        assert red.violation and red.action.longitudinal == "decelerate" and not red.degraded
        assert red.latency_ms["logic"] > 0 and "revision" in red.latency_ms
        # The window lives in the logic process (Redis): the red light persists... and retries are idempotent.
        again = rest.check(_step(1, "e2e", environment={"traffic_light": "red"}))
        assert again.action == red.action and again.strategy == red.strategy
        framed = rest.check(_step(1, "cam"), frame=_jpeg())
        assert "perception" in framed.latency_ms and framed.violated  # people and a bus right ahead
        assert rest.reset("e2e")
    with GuardClient(transport="grpc", grpc_target=gw["grpc"], api_key="e2e-key") as grpc_client:
        d = grpc_client.check(_step(2, "cam"))
        assert d.seq == 2 and d.trace_id


def test_a_remote_service_down_fails_clearly_and_quickly(topology: dict[str, object]) -> None:
    gw = topology["gateway"]
    assert isinstance(gw, dict)
    state = json.loads((Path(str(topology["run_dir"])) / "topology.json").read_text())
    os.killpg(int(state["pids"]["logic"]), signal.SIGKILL)
    time.sleep(0.3)
    with GuardClient(gw["http"], api_key="e2e-key", retries=0, timeout_s=5.0) as rest:
        started = time.monotonic()
        with pytest.raises(NotReady, match="logic"):
            rest.check(_step(1, "after-kill"))
        assert time.monotonic() - started < 3.0
