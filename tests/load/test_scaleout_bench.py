"""The scale-out benchmark's measuring parts (bench/redis_node.py) on a real Redis, and its summary and
projection (bench/scaleout.py) from synthetic runs (measuring is `python -m bench scaleout`'s job)."""

from __future__ import annotations

import math
import time
from typing import Any

import pytest

from bench.redis_node import Monitor, delta, replay, replayable, snapshot
from bench.scaleout import (
    FLEET_HZ,
    FLEET_VEHICLES,
    GATEWAY_UTILISATION,
    PROCESSES,
    SHARD_UTILISATION,
    _summary,
)
from tests.redis_server import RedisServer, sync_client

PREFIX = b"guardad-t:"
# Arguments MONITOR has to escape: quotes, backslashes, control and non-ASCII bytes, spaces.
AWKWARD = b'a "quoted" \\ back\nslash\r\t\x00\x07\x08\xff\xe2\x82\xac end'
SCRIPT = "redis.call('ZADD', KEYS[1], ARGV[1], ARGV[2]); return redis.call('ZCARD', KEYS[1])"


@pytest.fixture()
def node() -> Any:
    with RedisServer() as server:
        yield server


def _traffic(port: int) -> str:
    """What a gateway sends, in small: a window script (loaded first), a history write, a read."""
    with sync_client(port) as client:
        sha = client.script_load(SCRIPT)
        client.execute_command("EVALSHA", sha, 1, PREFIX + b"{t:s1}:window", 1, AWKWARD)
        client.execute_command("RPUSH", PREFIX + b"{t:s1}:inspector:decisions", AWKWARD)
        client.execute_command("ZADD", PREFIX + b"{t}:inspector:sessions", 1, b"s1")
        client.execute_command("ZRANGE", PREFIX + b"{t:s1}:window", 0, -1)
    return str(sha)


def test_monitor_keeps_what_clients_sent_byte_for_byte_and_counts_scripts_commands_by_part(node: Any) -> None:
    with Monitor(node.port) as monitor:
        with sync_client(node.port) as client:
            client.set(PREFIX + b"before", b"x")  # before `since`: left out
        time.sleep(0.01)
        since = time.time()
        sha = _traffic(node.port)
    capture = monitor.commands(since)
    assert capture.scripts == [[b"SCRIPT", b"LOAD", SCRIPT.encode()]]
    assert capture.sent["window"] == [
        [b"EVALSHA", sha.encode(), b"1", PREFIX + b"{t:s1}:window", b"1", AWKWARD],
        [b"ZRANGE", PREFIX + b"{t:s1}:window", b"0", b"-1"],
    ]
    assert capture.sent["history"] == [[b"RPUSH", PREFIX + b"{t:s1}:inspector:decisions", AWKWARD]]
    assert capture.sent["index"] == [[b"ZADD", PREFIX + b"{t}:inspector:sessions", b"1", b"s1"]]
    assert capture.scripted == {"window": 2}  # the script's ZADD and ZCARD
    assert all(c[:2] != [b"SET", PREFIX + b"before"] for cs in capture.sent.values() for c in cs)


def test_replay_reproduces_the_commands_under_a_prefix_per_copy(node: Any) -> None:
    with Monitor(node.port) as monitor:
        _traffic(node.port)
    capture = monitor.commands()
    commands = replayable([c for cs in capture.sent.values() for c in cs])
    with RedisServer() as empty:
        out = replay(empty.port, commands, copies=3, prefix=PREFIX, setup=capture.scripts)
        with sync_client(empty.port) as client:
            for k in range(3):
                moved = b"guardad-t-%d:" % k
                assert client.zrange(moved + b"{t:s1}:window", 0, -1) == [AWKWARD]
                assert client.lrange(moved + b"{t:s1}:inspector:decisions", 0, -1) == [AWKWARD]
            assert not client.exists(PREFIX + b"{t:s1}:window")
    assert out["requests"] == 3 * len(commands) and out["error_replies"] == 0
    # The node's work: each copy's 4 requests and the script's 2 commands.
    assert out["node"]["commands"] == 3 * (len(commands) + 2), out["node"]["calls"]
    assert out["node"]["calls"]["evalsha"] == 3 and out["requests_per_cpu_s"] > 0


def test_node_delta_counts_only_the_work_between_snapshots(node: Any) -> None:
    before = snapshot(node.port)
    with sync_client(node.port) as client:
        for i in range(5):
            client.set(f"k{i}", i)
    d = delta(before, snapshot(node.port))
    assert d["role"] == "master" and d["calls"] == {"set": 5} and d["commands"] == 5


def _run(topology: str, n: int, r: int, rps: float, cpu: float) -> dict[str, Any]:
    nodes = [{"role": "master", "commands": 2200, "calls": {"evalsha": 200}, "cpu_s": 0.03}]
    if topology == "cluster":
        nodes = [{"role": "master", "commands": 733, "calls": {"evalsha": 67}, "cpu_s": 0.01}] * 3
    driver = {"achieved_rps": rps, "decisions": 100, "server_cpu": cpu, "driver_cpu": 0.1, "errors": 0}
    return {
        "topology": topology,
        "processes": n,
        "round": r,
        "driver": driver | {"degraded": 0},
        "nodes": nodes,
    }


def test_summary_compares_the_cluster_with_standalone_per_process_count_and_projects_the_fleet() -> None:
    # The cluster answers 10% fewer decisions/s than standalone with 1 and 2 processes, 20% fewer with 4.
    runs = [
        run
        for r, speed in enumerate((1.0, 0.5, 1.0))  # the machine slows down in round 2: paired ratios hold
        for n in PROCESSES
        for run in (
            _run("standalone", n, r, 400.0 * speed, 1.0 * speed),
            _run("cluster", n, r, 400.0 * speed * (0.8 if n == 4 else 0.9), 1.0 * speed),
        )
    ]
    parts = {
        "window": {"node_cpu_us_per_decision": 40.0, "requests_per_decision": 1.0},
        "history": {"node_cpu_us_per_decision": 50.0, "requests_per_decision": 1.0},
        "index": {"node_cpu_us_per_decision": 10.0, "requests_per_decision": 0.1},
    }
    summary = _summary(runs, {"parts": parts})
    ratios = summary["cluster_vs_standalone"]
    assert [ratios[str(n)]["paired_ratio"] for n in PROCESSES] == [0.9, 0.9, 0.8]
    assert [ratios[str(n)]["met"] for n in PROCESSES] == [True, True, False]
    proj = summary["projection"]
    gateway_ms = 1000.0 * 1.0 / (400.0 * 0.9)  # the 1-process cluster runs' CPU per decision
    assert proj["gateway_cpu_ms_per_decision"] == pytest.approx(gateway_ms, abs=1e-3)
    rate = FLEET_VEHICLES * FLEET_HZ
    assert proj["gateway_cores"] == math.ceil(rate * gateway_ms / 1000.0 / GATEWAY_UTILISATION)
    # 30 ms of standalone master CPU over 100 decisions: 300 µs each; a shard at SHARD_UTILISATION of 1 core.
    assert proj["assumed"]["node_cpu_us_per_decision"] == 300.0
    assert proj["assumed"]["shards"] == math.ceil(rate / (1e6 / 300.0 * SHARD_UTILISATION))
    assert proj["assumed_windows_only"]["node_cpu_us_per_decision"] == 120.0  # 40% of it is the windows'
    assert proj["optimistic"]["node_cpu_us_per_decision"] == 100.0
    assert proj["client_requests_per_decision"] == 2.1
