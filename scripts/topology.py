"""The real topology as local processes: Redis, perception, logic, revision and the gateway, each its own
process talking over the network (``make up`` / ``make down``).

    python scripts/topology.py up   [--run-dir .run] [--base-port 8090] [--gateway-port 8080] [--gateway-grpc-port 50051]
    python scripts/topology.py down [--run-dir .run]

``up`` starts the processes detached (logs in the run dir), waits until every one answers ``/health/ready``
and prints the addresses as JSON; ``down`` stops what ``up`` recorded. The gateway listens where the embedded
``make run`` does, so clients need no change; auth is off unless ``GUARDAD_GATEWAY_API_KEYS`` is set.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

SERVICES = ("perception", "logic", "revision")


def _wait_http(url: str, timeout_s: float, proc: subprocess.Popen[bytes] | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"{url}: the process exited with status {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=1.0) as response:
                if response.status == 200:
                    return
        except (urllib.error.URLError, OSError):
            pass
        time.sleep(0.2)
    raise RuntimeError(f"{url} did not become ready within {timeout_s:.0f} s")


def _wait_redis(port: int, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    cli = shutil.which("redis-cli")
    while time.monotonic() < deadline:
        if (
            cli
            and subprocess.run([cli, "-p", str(port), "ping"], capture_output=True).stdout.strip() == b"PONG"
        ):
            return
        time.sleep(0.1)
    raise RuntimeError(f"redis on port {port} did not answer within {timeout_s:.0f} s")


def up(
    run_dir: Path, base_port: int, gateway_port: int, gateway_grpc_port: int, timeout_s: float
) -> dict[str, object]:
    run_dir.mkdir(parents=True, exist_ok=True)
    state_file = run_dir / "topology.json"
    if state_file.exists():
        raise RuntimeError(f"{state_file} exists: the topology is up already (make down first)")
    redis = shutil.which("redis-server")
    if redis is None:
        raise RuntimeError("redis-server is not installed (apt-get install redis-server)")
    guardad = str(Path(sys.executable).with_name("guardad"))
    ports = {name: (base_port + 2 * i + 1, base_port + 2 * i + 2) for i, name in enumerate(SERVICES)}
    redis_port = base_port
    pids: dict[str, int] = {}
    procs: dict[str, subprocess.Popen[bytes]] = {}

    def start(name: str, argv: list[str], env: dict[str, str]) -> None:
        log = open(run_dir / f"{name}.log", "ab")  # noqa: SIM115  # handed to the child
        proc = subprocess.Popen(
            argv, env={**os.environ, **env}, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        procs[name], pids[name] = proc, proc.pid

    try:
        start(
            "redis",
            [redis, "--port", str(redis_port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no"],
            {},
        )
        _wait_redis(redis_port, timeout_s)
        common = {"GUARDAD_HOST": "127.0.0.1"}
        for name, (http, grpc_port) in ports.items():
            env = {**common, "GUARDAD_PORT": str(http), "GUARDAD_GRPC_PORT": str(grpc_port)}
            if name == "logic":
                env |= {
                    "GUARDAD_LOGIC_STORE": "redis",
                    "GUARDAD_LOGIC_REDIS_URL": f"redis://127.0.0.1:{redis_port}/0",
                }
            start(name, [guardad, "serve", name], env)
        gateway_env = {
            **common,
            "GUARDAD_PORT": str(gateway_port),
            "GUARDAD_GRPC_PORT": str(gateway_grpc_port),
            "GUARDAD_GATEWAY_LOGIC_TARGET": f"127.0.0.1:{ports['logic'][1]}",
            "GUARDAD_GATEWAY_PERCEPTION_TARGET": f"127.0.0.1:{ports['perception'][1]}",
            "GUARDAD_GATEWAY_REVISION_TARGET": f"127.0.0.1:{ports['revision'][1]}",
        }
        if not os.environ.get("GUARDAD_GATEWAY_API_KEYS") and not os.environ.get(
            "GUARDAD_GATEWAY_API_KEYS_FILE"
        ):
            gateway_env["GUARDAD_GATEWAY_AUTH_DISABLED"] = os.environ.get(
                "GUARDAD_GATEWAY_AUTH_DISABLED", "true"
            )
        for name, (http, _) in ports.items():
            _wait_http(f"http://127.0.0.1:{http}/health/ready", timeout_s, procs[name])
        start("gateway", [guardad, "serve", "gateway"], gateway_env)
        _wait_http(f"http://127.0.0.1:{gateway_port}/health/ready", timeout_s, procs["gateway"])
    except BaseException:
        for pid in pids.values():
            _stop(pid)
        raise
    state: dict[str, object] = {
        "pids": pids,
        "redis": f"redis://127.0.0.1:{redis_port}/0",
        "services": {name: {"http": http, "grpc": g} for name, (http, g) in ports.items()},
        "gateway": {"http": f"http://127.0.0.1:{gateway_port}", "grpc": f"127.0.0.1:{gateway_grpc_port}"},
    }
    state_file.write_text(json.dumps(state, indent=2))
    return state


def _stop(pid: int, grace_s: float = 5.0) -> None:
    try:
        os.killpg(pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    deadline = time.monotonic() + grace_s
    while time.monotonic() < deadline:
        try:
            os.killpg(pid, 0)
        except ProcessLookupError:
            return
        try:
            os.waitpid(pid, os.WNOHANG)  # reap it when it is our child
        except ChildProcessError:
            pass
        time.sleep(0.05)
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def down(run_dir: Path) -> bool:
    state_file = run_dir / "topology.json"
    if not state_file.exists():
        return False
    state = json.loads(state_file.read_text())
    for name in ("gateway", *SERVICES, "redis"):
        pid = state["pids"].get(name)
        if pid is not None:
            _stop(int(pid))
    state_file.unlink()
    return True


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("command", choices=["up", "down"])
    parser.add_argument("--run-dir", type=Path, default=Path(".run"))
    parser.add_argument("--base-port", type=int, default=8090, help="redis; then http/grpc of each service")
    parser.add_argument("--gateway-port", type=int, default=8080)
    parser.add_argument("--gateway-grpc-port", type=int, default=50051)
    parser.add_argument("--timeout", type=float, default=60.0)
    args = parser.parse_args()
    if args.command == "down":
        print("stopped" if down(args.run_dir) else "nothing to stop")
        return 0
    try:
        state = up(args.run_dir, args.base_port, args.gateway_port, args.gateway_grpc_port, args.timeout)
    except RuntimeError as exc:
        print(f"topology: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(state))
    return 0


if __name__ == "__main__":
    sys.exit(main())
