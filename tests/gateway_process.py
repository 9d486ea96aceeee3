"""A gateway as its own process (``guardad serve`` of some environment) on free ports, for the install tests,
and the red-light step they decide with."""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import NamedTuple

import httpx

from tests.gateway.conftest import free_port

#: Straight ahead, driving fast, at a red light: decided as straight + decelerate, violating stop_for_red.
RED_STEP = {
    "session_id": "car-1",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"text": "The ego vehicle is going straight. The ego vehicle is driving fast."},
    "environment": {"traffic_light": "red"},
    "ego": {"speed": 8.0},
}


class Gateway(NamedTuple):
    url: str  # REST, http://127.0.0.1:PORT
    grpc_target: str  # 127.0.0.1:PORT


def gateway_env(**settings: str) -> dict[str, str]:
    """This process's environment without its GUARDAD_ settings, plus ``settings``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("GUARDAD_")}
    return {**env, **settings}


@contextmanager
def running_gateway(
    command: Sequence[str], env: dict[str, str], cwd: Path, ready_timeout_s: float = 60.0
) -> Iterator[Gateway]:
    """``command`` (a ``guardad`` invocation without ``serve``'s port options) serving on free ports, once its
    /health/ready answers 200; stopped on exit. Its stderr is shown if it exits early."""
    port, grpc_port = free_port(), free_port()
    server = subprocess.Popen(
        [*command, "serve", "--port", str(port), "--grpc-port", str(grpc_port)],
        env=env,
        cwd=cwd,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + ready_timeout_s
        while True:
            assert server.poll() is None, f"the gateway exited: {server.communicate()[1][-3000:]}"
            try:
                if httpx.get(f"{url}/health/ready", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert time.monotonic() < deadline, "the gateway did not become ready"
            time.sleep(0.2)
        yield Gateway(url, f"127.0.0.1:{grpc_port}")
    finally:
        server.terminate()
        server.wait(20)
        assert server.stderr is not None
        server.stderr.close()
