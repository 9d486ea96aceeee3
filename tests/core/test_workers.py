"""Several worker processes on one port (``GUARDAD_WORKERS``): refused setups, a real two-worker gateway
over Redis sharing its sessions across workers, clean stop on SIGTERM, fail-fast when a worker dies."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from services.core.errors import InvalidInput
from services.core.server import rest_sockets
from services.core.settings import ServerSettings
from services.core.workers import check_workers
from services.gateway.app import state_is_shared
from services.gateway.settings import GatewaySettings
from services.logic.settings import LogicSettings
from tests.redis_server import delete_prefixed, ensure_redis_url, free_port, unique_prefix

ROOT = Path(__file__).resolve().parents[2]


def test_multi_worker_setups_that_cannot_work_are_refused() -> None:
    check_workers(ServerSettings(workers=1, port=0), shared_state=False)  # one worker: anything goes
    with pytest.raises(InvalidInput, match="fixed ports"):
        check_workers(ServerSettings(workers=2, port=0), shared_state=True)
    with pytest.raises(InvalidInput, match="shared between processes"):
        check_workers(ServerSettings(workers=2, port=8080, grpc_port=50051), shared_state=False)
    redis = LogicSettings(store="redis")
    assert state_is_shared(GatewaySettings(), redis)
    assert not state_is_shared(GatewaySettings(), LogicSettings(store="memory"))
    assert not state_is_shared(GatewaySettings(history_store="memory"), redis)
    assert state_is_shared(GatewaySettings(logic_target="logic:50052", history_store="off"), LogicSettings())


async def test_shared_port_sockets_get_tcp_nodelay() -> None:
    """The SO_REUSEPORT socket must be marked TCP, or asyncio leaves Nagle on for its connections and every
    response (header and body written separately) waits out the client's delayed ACK."""
    import socket

    sockets = rest_sockets(ServerSettings(workers=2, port=free_port(), grpc_port=free_port()))
    assert sockets is not None
    (sock,) = sockets
    assert sock.getsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT) == 1
    accepted: asyncio.Future[int] = asyncio.get_running_loop().create_future()

    class Probe(asyncio.Protocol):
        def connection_made(self, transport: asyncio.BaseTransport) -> None:
            raw = transport.get_extra_info("socket")
            accepted.set_result(raw.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
            transport.close()

    server = await asyncio.get_running_loop().create_server(Probe, sock=sock)
    try:
        _, writer = await asyncio.open_connection(*sock.getsockname()[:2])
        assert await asyncio.wait_for(accepted, 5) == 1
        writer.close()
    finally:
        server.close()
        await server.wait_closed()
    assert rest_sockets(ServerSettings(workers=1)) is None  # one worker: uvicorn binds as usual


def test_the_cli_refuses_workers_on_the_memory_store() -> None:
    import subprocess

    env = {**os.environ, "GUARDAD_LOGIC_STORE": "memory", "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "clients.cli", "serve", "--workers", "2", "--port", str(free_port())],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "shared between processes" in proc.stderr


# --- a real two-worker gateway ------------------------------------------------------------------------------
@dataclass
class Served:
    proc: asyncio.subprocess.Process
    port: int
    url: str


@pytest.fixture
async def two_workers() -> AsyncIterator[Served]:
    url, prefix = ensure_redis_url(), unique_prefix()
    port, grpc_port = free_port(), free_port()
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "GUARDAD_WORKERS": "2",
        "GUARDAD_PORT": str(port),
        "GUARDAD_GRPC_PORT": str(grpc_port),
        "GUARDAD_LOGIC_STORE": "redis",
        "GUARDAD_LOGIC_REDIS_URL": url,
        "GUARDAD_LOGIC_REDIS_PREFIX": prefix,
        "GUARDAD_GATEWAY_AUTH_DISABLED": "true",
        "GUARDAD_GATEWAY_PERCEPTION": "false",
    }
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "clients.cli", "serve", env=env, stderr=asyncio.subprocess.DEVNULL
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        async with httpx.AsyncClient() as client:
            # Ready once both workers listen on both ports (the first one answers before the second is up).
            while (
                len(workers := _children(proc.pid)) < 2
                or len(_listening(port, workers)) < 2
                or len(_listening(grpc_port, workers)) < 2
                or not await _ready(client, base)
            ):
                assert proc.returncode is None and time.monotonic() < deadline, "the workers did not start"
                await asyncio.sleep(0.2)
        yield Served(proc, port, base)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        for child in _children(proc.pid):
            os.kill(child, signal.SIGKILL)
        await delete_prefixed(url, prefix)


async def _ready(client: httpx.AsyncClient, base: str) -> bool:
    try:
        return (await client.get(f"{base}/health/ready")).status_code == 200
    except httpx.TransportError:
        return False


def _children(pid: int) -> list[int]:
    """The worker processes of server ``pid`` (not multiprocessing's resource tracker)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"spawn_main" in _cmdline(entry):
                out.append(int(entry.name))
    return out


def _cmdline(proc: Path) -> bytes:
    try:
        return (proc / "cmdline").read_bytes()
    except OSError:
        return b""


def _sockets(port: int, state: str) -> dict[str, int]:
    """Inode -> remote port of the TCP sockets on local ``port`` in ``state`` (01 established, 0A listen)."""
    found: dict[str, int] = {}
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            fields = line.split()
            local, remote, st, inode = fields[1], fields[2], fields[3], fields[9]
            if st == state and int(local.rsplit(":", 1)[1], 16) == port:
                found[inode] = int(remote.rsplit(":", 1)[1], 16)
    return found


def _listening(port: int, pids: list[int]) -> set[int]:
    """The workers that listen on ``port`` already."""
    inodes = set(_sockets(port, "0A"))
    return {pid for pid in pids if inodes & _socket_inodes(pid)}


def _socket_inodes(pid: int) -> set[str]:
    out = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            out.add(target[8:-1])
    return out


def _server_of_connections(port: int, pids: list[int]) -> dict[int, int]:
    """Client port of each established connection to ``port`` -> the pid of the worker holding it."""
    return _owners(_sockets(port, "01"), pids)


def _owners(inode_to_client: dict[str, int], pids: list[int]) -> dict[int, int]:
    owners: dict[int, int] = {}
    for pid in pids:
        for inode in _socket_inodes(pid) & set(inode_to_client):
            owners[inode_to_client[inode]] = pid
    return owners


def _step(seq: int, light: str) -> dict[str, object]:
    return {
        "session_id": "across",
        "seq": seq,
        "timestamp": float(seq),
        "action": {"lateral": "straight", "longitudinal": "accelerate"},
        "environment": {"traffic_light": light},
    }


class Connection:
    """One keep-alive HTTP/1.1 connection (raw, so the test knows its local port and thus its worker)."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer
        self.local_port: int = writer.get_extra_info("sockname")[1]

    @classmethod
    async def open(cls, port: int) -> Connection:
        return cls(*await asyncio.open_connection("127.0.0.1", port))

    async def request(
        self, method: str, path: str, body: dict[str, object] | None = None, *, text: bool = False
    ) -> tuple[int, Any]:
        payload = b"" if body is None else json.dumps(body).encode()
        head = f"{method} {path} HTTP/1.1\r\nhost: guard\r\ncontent-type: application/json\r\n"
        self.writer.write(f"{head}content-length: {len(payload)}\r\n\r\n".encode() + payload)
        status_line = await self.reader.readline()
        length = 0
        while (line := await self.reader.readline()) not in (b"\r\n", b""):
            name, _, value = line.decode().partition(":")
            if name.lower() == "content-length":
                length = int(value)
        data = await self.reader.readexactly(length)
        if text:
            return int(status_line.split()[1]), data.decode()
        return int(status_line.split()[1]), json.loads(data) if data else None

    def close(self) -> None:
        self.writer.close()


async def test_workers_share_the_port_and_the_sessions(two_workers: Served) -> None:
    workers = _children(two_workers.proc.pid)
    assert len(workers) == 2
    # Connections opened anew: the kernel spreads them over both workers.
    connections = [await Connection.open(two_workers.port) for _ in range(16)]
    try:
        for c in connections:
            assert (await c.request("GET", "/health/live"))[0] == 200
        owners = _server_of_connections(two_workers.port, workers)
        assert set(owners.values()) == set(workers), "both workers must hold connections"
        first, second = (next(c for c in connections if owners[c.local_port] == pid) for pid in workers)
        # A session whose steps land on different workers: the red light one worker saw still holds on the
        # other after it dropped out of view, because the window lives in Redis.
        status, red = await first.request("POST", "/v1/guard/check", _step(1, "red"))
        assert status == 200 and red["violation"]
        status, gone = await second.request("POST", "/v1/guard/check", _step(2, "none"))
        assert status == 200 and [v["constraint"] for v in gone["violated"]] == ["stop_for_red"]
        # The same step retried on the first worker (whose cached window is now outdated): the same answer.
        status, again = await first.request("POST", "/v1/guard/check", _step(2, "none"))
        assert status == 200 and again["action"] == gone["action"] and again["seq"] == 2
        status, fresh = await first.request(
            "POST", "/v1/guard/check", {**_step(1, "none"), "session_id": "new"}
        )
        assert status == 200 and not fresh["violation"]
    finally:
        for c in connections:
            c.close()
    # SIGTERM: every worker stops and the server exits 0.
    two_workers.proc.send_signal(signal.SIGTERM)
    assert await asyncio.wait_for(two_workers.proc.wait(), 30) == 0
    assert not any(_alive(pid) for pid in workers)


def _samples(exposition: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    return {
        (sample.name, tuple(sorted(sample.labels.items()))): sample.value
        for family in text_string_to_metric_families(exposition)
        for sample in family.samples
    }


def _total(samples: dict[tuple[str, tuple[tuple[str, str], ...]], float], name: str, **labels: str) -> float:
    return sum(v for (n, ls), v in samples.items() if n == name and set(labels.items()) <= set(ls))


async def test_one_scrape_sees_every_worker(two_workers: Served) -> None:
    """Prometheus multiprocess mode: /metrics on either worker reports the decisions and errors of both,
    and guardad_build_info once per version pair (not once per worker)."""
    workers = _children(two_workers.proc.pid)
    connections = [await Connection.open(two_workers.port) for _ in range(16)]
    try:
        for c in connections:
            assert (await c.request("GET", "/health/live"))[0] == 200
        owners = _server_of_connections(two_workers.port, workers)
        assert set(owners.values()) == set(workers), "both workers must hold connections"
        first, second = (next(c for c in connections if owners[c.local_port] == pid) for pid in workers)
        for seq in (1, 2, 3):
            step = {**_step(seq, "green"), "session_id": "metrics-a"}
            assert (await first.request("POST", "/v1/guard/check", step))[0] == 200
        step = {**_step(1, "red"), "session_id": "metrics-b"}
        assert (await second.request("POST", "/v1/guard/check", step))[0] == 200
        assert (await second.request("POST", "/v1/guard/check", {"seq": 1}))[0] == 400
        for conn in (first, second):
            status, text = await conn.request("GET", "/metrics", text=True)
            assert status == 200
            samples = _samples(text)
            assert _total(samples, "guardad_decisions_total") == 4
            assert _total(samples, "guardad_decisions_total", outcome="violation") == 1
            assert _total(samples, "guardad_errors_total", transport="rest", error="INVALID_INPUT") == 1
            assert _total(samples, "guardad_request_seconds_count", method="/v1/guard/check") == 5
            build = [ls for (n, ls), v in samples.items() if n == "guardad_build_info" and v == 1]
            assert len(build) == 1 and dict(build[0])["rules_version"]
            assert _total(samples, "guardad_dependency_up", dependency="redis") == 1
    finally:
        for c in connections:
            c.close()


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


async def test_a_dying_worker_stops_the_server(two_workers: Served) -> None:
    workers = _children(two_workers.proc.pid)
    os.kill(workers[0], signal.SIGKILL)
    assert await asyncio.wait_for(two_workers.proc.wait(), 30) == 1
    assert not _alive(workers[1])
