"""One Redis node's side of a benchmark: what it executed and the CPU it used between two snapshots, and its
ceiling under a recorded command mix.

- :func:`snapshot` / :func:`delta`: ``INFO commandstats`` and ``INFO cpu`` before and after a run. Commandstats
  count the commands a script runs (``redis.call``) as well as the ones clients send: that is the node's work.
- :class:`Monitor`: ``MONITOR`` on a node while a gateway runs, split into the commands clients sent (in the
  order the node executed them) and the ones scripts ran.
- :func:`replay`: those client commands sent again to an empty node with ``redis-cli --pipe`` (many copies,
  each under its own key prefix, so every copy takes the same script paths as the original): the node's
  throughput and CPU for exactly that mix, fully pipelined (an upper bound: a gateway pipelines only what
  is in flight at once, and each of its round trips costs the node a read and a write more).
"""

from __future__ import annotations

import re
import shutil
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from tests.redis_server import HOST, sync_client

# Connection set-up and introspection: replaying them would change redis-cli's connection (HELLO 3 switches
# it to RESP3) or measure nothing of the workload.
NOT_REPLAYED = frozenset(
    {b"HELLO", b"CLIENT", b"AUTH", b"SELECT", b"INFO", b"CONFIG", b"PING", b"QUIT", b"RESET"}
    | {b"SUBSCRIBE", b"PSUBSCRIBE", b"SSUBSCRIBE", b"UNSUBSCRIBE", b"PUNSUBSCRIBE", b"SUNSUBSCRIBE"}
)
# Counted by commandstats but not the workload's: the snapshots' own calls, a connection's handshake, the
# ECHO that redis-cli --pipe ends with.
_NOT_WORK = frozenset({"info", "role", "hello", "auth", "select", "echo"})
# A MONITOR line: +<time> [<db> <client address, or "lua" for a script's command>] "arg" "arg" ...
_LINE = re.compile(rb"^\+(?P<time>\d+\.\d+) \[\d+ (?P<source>[^\]]+)\] (?P<args>.*)$")
_ESCAPES = {b"n": b"\n", b"r": b"\r", b"t": b"\t", b"a": b"\a", b"b": b"\b", b"\\": b"\\", b'"': b'"'}


@dataclass(frozen=True)
class NodeSnapshot:
    port: int
    role: str
    calls: dict[str, int]
    cpu_s: float


def snapshot(port: int) -> NodeSnapshot:
    with sync_client(port) as client:
        stats = client.info("commandstats")
        cpu = client.info("cpu")
        role = client.execute_command("ROLE")[0].decode()
    calls = {name.removeprefix("cmdstat_"): int(v["calls"]) for name, v in stats.items()}
    return NodeSnapshot(port, role, calls, float(cpu["used_cpu_user"]) + float(cpu["used_cpu_sys"]))


def delta(before: NodeSnapshot, after: NodeSnapshot) -> dict[str, Any]:
    """What the node did between the snapshots (the stats calls and connection set-up left out)."""
    calls = {
        name: n - before.calls.get(name, 0)
        for name, n in after.calls.items()
        if n > before.calls.get(name, 0) and name not in _NOT_WORK and not name.startswith("client|")
    }
    return {
        "port": after.port,
        "role": after.role,
        "calls": dict(sorted(calls.items(), key=lambda kv: -kv[1])),
        "commands": sum(calls.values()),
        "cpu_s": round(after.cpu_s - before.cpu_s, 4),
    }


class Monitor:
    """``MONITOR`` on the node at ``port`` from enter to exit (a thread keeps the raw bytes; parsed after)."""

    def __init__(self, port: int) -> None:
        self._sock = socket.create_connection((HOST, port), timeout=5.0)
        self._chunks: list[bytes] = []
        self._thread = threading.Thread(target=self._read, name="redis-monitor", daemon=True)

    def _read(self) -> None:
        while True:
            try:
                chunk = self._sock.recv(1 << 20)
            except OSError:
                return
            if not chunk:
                return
            self._chunks.append(chunk)

    def __enter__(self) -> Self:
        self._sock.sendall(b"MONITOR\r\n")
        self._sock.settimeout(None)
        self._thread.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        time.sleep(0.2)  # what the node executed last is still on its way
        self._sock.shutdown(socket.SHUT_RDWR)
        self._sock.close()
        self._thread.join(timeout=5.0)

    def commands(self, since: float = 0.0) -> Capture:
        """What the node executed from ``since`` (unix time) on; see :func:`parse_monitor`."""
        return parse_monitor(b"".join(self._chunks), since)


@dataclass
class Capture:
    """A MONITOR capture, each command attributed to the part of GuardAD whose key it names (:func:`part`)."""

    sent: dict[str, list[list[bytes]]] = field(default_factory=dict)  # part -> by clients, in execution order
    scripted: dict[str, int] = field(default_factory=dict)  # part -> commands its scripts ran
    scripts: list[list[bytes]] = field(default_factory=list)  # every SCRIPT LOAD, also from before ``since``


def part(args: list[bytes]) -> str:
    """By the keys a command names: 'window' (the logic's session windows), 'index' (the inspector's
    per-tenant index of sessions: one key, so one Cluster slot, per tenant), 'history' (the inspector's
    per-session keys) or 'other'."""
    if any(a.endswith(b":window") for a in args):
        return "window"
    if any(a.endswith(b":inspector:sessions") for a in args):
        return "index"
    if any(b":inspector:" in a for a in args):
        return "history"
    return "other"


def parse_monitor(data: bytes, since: float = 0.0) -> Capture:
    """MONITOR output (its first line is +OK) from ``since`` on; SCRIPT LOADs from any time, once each."""
    out = Capture()
    for line in data.split(b"\r\n"):
        match = _LINE.match(line)
        if match is None:
            continue  # +OK, or a line cut off at the end
        args = _arguments(match["args"])
        if args[:2] in ([b"SCRIPT", b"LOAD"], [b"script", b"load"]):
            if args not in out.scripts:
                out.scripts.append(args)
            continue
        if float(match["time"]) < since:
            continue
        if match["source"] == b"lua":
            out.scripted[part(args)] = out.scripted.get(part(args), 0) + 1
        else:
            out.sent.setdefault(part(args), []).append(args)
    return out


def _arguments(text: bytes) -> list[bytes]:
    """The quoted, C-escaped arguments of a MONITOR line (sdscatrepr: \\n \\r \\t \\a \\b \\\\ \\" \\xHH)."""
    args: list[bytes] = []
    i, n = 0, len(text)
    while i < n:
        if text[i : i + 1] != b'"':
            i += 1  # the space between arguments
            continue
        i += 1
        out = bytearray()
        while text[i : i + 1] != b'"':
            c = text[i : i + 1]
            if c == b"\\":
                nxt = text[i + 1 : i + 2]
                if nxt == b"x":
                    out += bytes([int(text[i + 2 : i + 4], 16)])
                    i += 4
                    continue
                out += _ESCAPES[nxt]
                i += 2
                continue
            out += c
            i += 1
        args.append(bytes(out))
        i += 1
    return args


def resp(command: list[bytes]) -> bytes:
    """A command in the Redis protocol (what ``redis-cli --pipe`` reads)."""
    parts = [b"*%d\r\n" % len(command)]
    for arg in command:
        parts.append(b"$%d\r\n%s\r\n" % (len(arg), arg))
    return b"".join(parts)


def replayable(commands: list[list[bytes]]) -> list[list[bytes]]:
    return [c for c in commands if c and c[0].upper() not in NOT_REPLAYED]


def replay(
    port: int, commands: list[list[bytes]], *, copies: int, prefix: bytes, setup: Sequence[list[bytes]] = ()
) -> dict[str, Any]:
    """Send ``setup`` (e.g. the SCRIPT LOADs), then ``copies`` copies of ``commands`` to the (empty) node at
    ``port`` with ``redis-cli --pipe``, copy ``k`` with every argument that starts with ``prefix`` moved under
    ``prefix-k``: the node's rate for this mix, with its CPU and what it executed."""
    cli = shutil.which("redis-cli")
    if cli is None:
        raise RuntimeError("redis-cli is missing (it ships with redis-server)")
    with sync_client(port) as client:
        for command in setup:
            client.execute_command(*command)
    with tempfile.NamedTemporaryFile(prefix="guardad-replay-", suffix=".resp", delete=False) as f:
        path = Path(f.name)
        for k in range(copies):
            moved = prefix.rstrip(b":") + b"-%d:" % k
            for command in commands:
                f.write(resp([moved + a[len(prefix) :] if a.startswith(prefix) else a for a in command]))
    try:
        before = snapshot(port)
        started = time.perf_counter()
        with path.open("rb") as stdin:
            result = subprocess.run(
                [cli, "-h", HOST, "-p", str(port), "--pipe"],
                stdin=stdin,
                capture_output=True,
                text=True,
                timeout=600,
            )
        wall = time.perf_counter() - started
        after = snapshot(port)
    finally:
        path.unlink(missing_ok=True)
    # --pipe exits 1 when any reply is an error; those are counted, not fatal (a replay repeats the original's).
    replies = re.search(r"errors: (\d+), replies: (\d+)", result.stdout)
    if replies is None or int(replies[2]) != copies * len(commands):
        raise RuntimeError(f"redis-cli --pipe failed: {result.stdout[-2000:]}{result.stderr[-2000:]}")
    node = delta(before, after)
    return {
        "copies": copies,
        "requests": copies * len(commands),
        "error_replies": int(replies[1]),
        "wall_s": round(wall, 3),
        "node": node,
        "requests_per_s": round(copies * len(commands) / wall),
        "commands_per_s": round(node["commands"] / wall),
        # 1.0: the node's one thread was busy throughout; below, it waited (for the sender, or for a core).
        "node_cpu_share": round(node["cpu_s"] / wall, 3),
        # The rate with a core of its own (Redis runs commands on one thread): on a shared machine the wall
        # clock's rate is the machine's, this one the node's.
        "requests_per_cpu_s": round(copies * len(commands) / max(node["cpu_s"], 1e-9)),
    }
