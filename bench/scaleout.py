"""Scale-out: decisions/s with 1, 2 and 4 gateway processes against a standalone Redis and against a Redis
Cluster, side by side in one run; the Redis operations and the gateway CPU per decision; one Redis node's
ceiling under the same command mix; and what a fleet needs (issue #17, item 4).

- The gateway is the gateway benchmark's server (``bench/gateway.py``: the guard as ``guardad serve`` runs it,
  embedded, auth on, the inspector's history in Redis as deployed), with ``GUARDAD_WORKERS`` = 1, 2, 4
  processes on the same ports, driven over REST by that benchmark's closed-loop driver (``CONCURRENCY``
  sessions in flight, one step each at a time; a session's steps reach any process). Nothing is pinned: the
  server processes, the driver and Redis share the machine's cores.
- Redis: a private standalone server, and a local Cluster of 3 masters and 3 replicas
  (``tests/redis_server.py``, the tests' own start-up), both started once for the whole run on free ports,
  so no other work's commands reach their statistics.
- Each configuration's server is started and warmed up once and serves every round; the configurations are
  interleaved over ``ROUNDS`` rounds, standalone and cluster back to back for each process count (the order
  reversed every other round).
- Per configuration: each node's ``INFO commandstats`` and CPU over the saturation run (bench/redis_node.py),
  the gateway's CPU (every process of it) over the same run.
- The ceiling: one extra 1-process run on a fresh standalone node under ``MONITOR``; the commands clients
  sent are replayed (``redis-cli --pipe``), the session windows, the inspector's history and its per-tenant
  index apart, each to an empty node, many copies under their own key prefixes; a node's ceiling is one
  core over its CPU per decision.
- The projection (``_projection``) turns these into gateway cores and Cluster shards for ``FLEET_VEHICLES``
  at ``FLEET_HZ``.

    python -m bench scaleout      # about 10 minutes on a shared 2-core machine; bench/results/scaleout.{json,md}
    python -m bench.scaleout --render   # scaleout.md again from scaleout.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from bench.common import machine, write
from bench.gateway import CONCURRENCY, _cpus, _run_driver, _Server
from bench.redis_node import Monitor, delta, replay, replayable, snapshot
from tests.redis_server import HOST, RedisClusterServers, RedisServer

PROCESSES = (1, 2, 4)
TOPOLOGIES = ("standalone", "cluster")
ROUNDS = 3
SATURATION_S = 3.0
WARMUP_S = 0.5
PREFIX = "guardad-scaleout:"
TARGET = 0.15  # the cluster within 15% of standalone's decisions/s for the same processes (issue #17)
# The projection.
FLEET_VEHICLES = 10_000
FLEET_HZ = 10.0
GATEWAY_UTILISATION = 0.7  # the gateway HPA's averageUtilization (deploy/k8s/gateway.yaml)
SHARD_UTILISATION = 0.5  # of a master's measured ceiling: a failover doubles a surviving node's load, spikes
CAPTURE_S = 3.0
LOG = Path(tempfile.gettempdir()) / "guardad-bench-scaleout-server.log"
REPLAY_REQUESTS = 60_000
# Replayed apart: what the logic needs, and what the inspector adds (per session; the per-tenant index).
PARTS = {
    "window": ("window", "other"),
    "history": ("history",),
    "index": ("index",),
}  # at least this many requests replayed, for a measurable wall time


def _env(topology: str, cluster: RedisClusterServers) -> dict[str, str]:
    if topology == "standalone":
        return {}
    return {
        "GUARDAD_LOGIC_REDIS_MODE": "cluster",
        "GUARDAD_LOGIC_REDIS_CLUSTER_NODES": ",".join(cluster.nodes),
    }


def _start(processes: int, url: str, env: dict[str, str], tag: str) -> _Server:
    """A gateway with ``processes`` workers, warmed up (its windows cached, its scripts loaded)."""
    server = _Server(
        "--workers", str(processes), "--redis-url", url, "--prefix", PREFIX,
        cpus=None, log=LOG, env=env,
    )  # fmt: skip
    try:
        _run_driver(server, None, transport="rest", duration_s=WARMUP_S, tag=tag)
    except BaseException:
        server.stop()
        raise
    return server


def _saturate(server: _Server, nodes: list[int], tag: str, *, sat_s: float) -> dict[str, Any]:
    """One saturation run, with every node's counters around it."""
    before = [snapshot(port) for port in nodes]
    out = _run_driver(server, None, transport="rest", duration_s=sat_s, tag=tag)
    after = [snapshot(port) for port in nodes]
    return {"driver": out, "nodes": [delta(b, a) for b, a in zip(before, after, strict=True)]}


def _per_decision(run: dict[str, Any]) -> dict[str, Any]:
    """A run's costs per decision: gateway CPU, commands (all nodes, masters) and Redis CPU."""
    d = run["driver"]
    decisions = max(d["decisions"], 1)
    masters = [n for n in run["nodes"] if n["role"] == "master"]
    replicas = [n for n in run["nodes"] if n["role"] != "master"]
    master_commands = [n["commands"] for n in masters]
    return {
        "decisions_per_s": d["achieved_rps"],
        "gateway_cpu_ms": 1000.0 * d["server_cpu"] / max(d["achieved_rps"], 1e-9),
        "gateway_cores": d["server_cpu"],
        "driver_cores": d["driver_cpu"],
        "master_commands": sum(master_commands) / decisions,
        "evalsha": sum(n["calls"].get("evalsha", 0) for n in masters) / decisions,
        "master_cpu_us": 1e6 * sum(n["cpu_s"] for n in masters) / decisions,
        "replica_cpu_us": 1e6 * sum(n["cpu_s"] for n in replicas) / decisions,
        # How evenly the masters share the work: the busiest one's commands over the mean (1.0: even).
        "busiest_master_share": max(master_commands) / max(statistics.fmean(master_commands), 1e-9),
        "errors": d["errors"],
        "degraded": d["degraded"],
    }


def _capture_and_replay(*, capture_s: float) -> dict[str, Any]:
    """The command mix of a warmed-up 1-process gateway on a standalone node, and an empty node's rate and
    CPU for it, the session windows and the inspector's history replayed apart (each on a fresh node)."""
    with RedisServer() as node:
        with Monitor(node.port) as monitor:
            server = _start(1, node.url, {}, "capw")
            try:
                since = time.time()  # MONITOR stamps commands with the unix time
                measured = _run_driver(server, None, transport="rest", duration_s=capture_s, tag="cap")
            finally:
                server.stop()
        capture = monitor.commands(since)
    decisions = max(1, measured["decisions"])
    parts: dict[str, Any] = {}
    for name, group in PARTS.items():
        commands = replayable([c for p in group for c in capture.sent.get(p, [])])
        copies = max(1, math.ceil(REPLAY_REQUESTS / max(len(commands), 1)))
        with RedisServer() as empty:
            replayed = replay(
                empty.port, commands, copies=copies, prefix=PREFIX.encode(), setup=capture.scripts
            )
        by_name: dict[str, int] = {}
        for c in commands:
            by_name[c[0].decode().lower()] = by_name.get(c[0].decode().lower(), 0) + 1
        cpu_us = 1e6 * replayed["node"]["cpu_s"] / (copies * decisions)
        parts[name] = {
            "requests_per_decision": round(len(commands) / decisions, 3),
            "requests_by_command": dict(sorted(by_name.items(), key=lambda kv: -kv[1])),
            "script_commands_per_decision": round(
                sum(capture.scripted.get(p, 0) for p in group) / decisions, 3
            ),
            "commands_per_decision": round(replayed["node"]["commands"] / (copies * decisions), 3),
            "node_cpu_us_per_decision": round(cpu_us, 2),
            "decisions_per_node_cpu_s": round(1e6 / max(cpu_us, 1e-9)),
            "replay": replayed,
        }
    total_us = sum(p["node_cpu_us_per_decision"] for p in parts.values())
    return {
        "captured_decisions": decisions,
        "captured_decisions_per_s": measured["achieved_rps"],
        "parts": parts,
        "node_cpu_us_per_decision": round(total_us, 2),
        "decisions_per_node_cpu_s": round(1e6 / max(total_us, 1e-9)),
    }


def measure(*, rounds: int = ROUNDS, quick: bool = False) -> dict[str, Any]:
    scale = 0.5 if quick else 1.0
    sat_s = SATURATION_S * scale
    started = time.monotonic()
    results: dict[str, Any] = {
        "machine": machine(),
        "rounds": rounds,
        "processes": list(PROCESSES),
        "concurrency": CONCURRENCY,
        "saturation_s": sat_s,
        "load_average_at_start": list(os.getloadavg()),
    }
    runs: list[dict[str, Any]] = []
    configs = [(t, n) for n in PROCESSES for t in TOPOLOGIES]
    LOG.write_bytes(b"")
    with RedisServer() as standalone, RedisClusterServers() as cluster, ExitStack() as servers:
        results["cluster"] = {"masters": len(cluster.primaries()), "nodes": len(cluster.ports)}
        nodes = {"standalone": [standalone.port], "cluster": cluster.ports}
        urls = {"standalone": standalone.url, "cluster": f"redis://{HOST}:{cluster.ports[0]}/0"}
        # Every gateway is started (and warmed up) once and serves every round; idle, it costs nothing.
        gateways: dict[tuple[str, int], _Server] = {}
        for topology, n in configs:
            print(f"scaleout: starting {topology}, {n} process(es)", flush=True)
            gateways[topology, n] = _start(n, urls[topology], _env(topology, cluster), f"w{topology[0]}{n}")
            servers.callback(gateways[topology, n].stop)
        for r in range(rounds):
            for topology, n in configs if r % 2 == 0 else reversed(configs):
                print(f"scaleout: round {r + 1}/{rounds}, {topology}, {n} process(es)", flush=True)
                run = _saturate(gateways[topology, n], nodes[topology], f"{topology[0]}{n}r{r}", sat_s=sat_s)
                runs.append(run | {"topology": topology, "processes": n, "round": r})
    print("scaleout: one node's ceiling (capture, replay)", flush=True)
    results["ceiling"] = _capture_and_replay(capture_s=CAPTURE_S * scale)
    results["runs"] = runs
    results["load_average_at_end"] = list(os.getloadavg())
    results["duration_s"] = round(time.monotonic() - started, 1)
    results["summary"] = _summary(runs, results["ceiling"])
    return results


def _median(xs: list[float], digits: int = 3) -> float:
    return round(statistics.median(xs), digits)


def _summary(runs: list[dict[str, Any]], ceiling: dict[str, Any]) -> dict[str, Any]:
    table: dict[str, dict[str, Any]] = {}
    for topology in TOPOLOGIES:
        for n in PROCESSES:
            mine = sorted(
                (r for r in runs if r["topology"] == topology and r["processes"] == n),
                key=lambda r: r["round"],
            )
            costs = [_per_decision(r) for r in mine]
            row: dict[str, Any] = {
                key: _median([c[key] for c in costs]) for key in costs[0] if key not in ("errors", "degraded")
            }
            row["per_round_decisions_per_s"] = [c["decisions_per_s"] for c in costs]
            row["errors"] = sum(c["errors"] for c in costs)
            row["degraded"] = sum(c["degraded"] for c in costs)
            table[f"{topology}/{n}"] = row
    ratios: dict[str, dict[str, Any]] = {}
    for n in PROCESSES:
        s, c = table[f"standalone/{n}"], table[f"cluster/{n}"]
        paired = [
            a / max(b, 1e-9)
            for a, b in zip(c["per_round_decisions_per_s"], s["per_round_decisions_per_s"], strict=True)
        ]
        ratio = c["decisions_per_s"] / max(s["decisions_per_s"], 1e-9)
        ratios[str(n)] = {
            "ratio": round(ratio, 3),
            "paired_ratio": _median(paired),
            "cpu_ratio": round(c["gateway_cpu_ms"] / max(s["gateway_cpu_ms"], 1e-9), 3),
            "met": 1.0 - ratio <= TARGET,
        }
    return {"table": table, "cluster_vs_standalone": ratios, "projection": _projection(table, ceiling)}


def _projection(table: dict[str, dict[str, Any]], ceiling: dict[str, Any]) -> dict[str, Any]:
    """What FLEET_VEHICLES at FLEET_HZ need, each part at its planned utilisation.

    Gateway cores: the 1-process cluster runs' CPU per decision (the only runs whose gateway had no other
    gateway process beside it). Masters: a node's ceiling is one core (Redis runs commands on one thread), so
    decisions per shard = 1 s / the node CPU per decision. Assumed: the standalone node's CPU per decision
    under the 1-process gateway's real traffic (each request its own round trip, as many gateways' requests
    mostly are); the replayed mix, fully pipelined, is the optimistic bound. The parts' shares (windows,
    history, the per-tenant index) come from the replay."""
    rate = FLEET_VEHICLES * FLEET_HZ
    gateway_ms = table["cluster/1"]["gateway_cpu_ms"]
    parts = {k: v["node_cpu_us_per_decision"] for k, v in ceiling["parts"].items()}
    replayed_us = sum(parts.values())
    live_us = table["standalone/1"]["master_cpu_us"]

    def plan(us_per_decision: float) -> dict[str, Any]:
        per_shard = 1e6 / us_per_decision * SHARD_UTILISATION
        return {
            "node_cpu_us_per_decision": round(us_per_decision, 2),
            "decisions_per_shard_s": round(per_shard),
            "shards": math.ceil(rate / per_shard),
        }

    window_share = parts["window"] / replayed_us
    index_us = live_us * parts["index"] / replayed_us
    return {
        "decisions_per_s": rate,
        "gateway_cpu_ms_per_decision": gateway_ms,
        "decisions_per_core_s": round(1000.0 / gateway_ms, 1),
        "gateway_utilisation": GATEWAY_UTILISATION,
        "gateway_cores": math.ceil(rate * gateway_ms / 1000.0 / GATEWAY_UTILISATION),
        "shard_utilisation": SHARD_UTILISATION,
        "master_commands_per_decision": max(table[f"cluster/{n}"]["master_commands"] for n in PROCESSES),
        "client_requests_per_decision": round(
            sum(v["requests_per_decision"] for v in ceiling["parts"].values()), 3
        ),
        "window_share_of_node_cpu": round(window_share, 3),
        "assumed": plan(live_us),
        "assumed_windows_only": plan(live_us * window_share),
        "optimistic": plan(replayed_us),
        "optimistic_windows_only": plan(parts["window"]),
        # The index is one key per tenant: all of a tenant's index updates run on one master, whatever the
        # number of shards; the most one tenant can send with the inspector on, at that utilisation.
        "index_decisions_per_tenant_s": round(1e6 / max(index_us, 1e-9) * SHARD_UTILISATION),
    }


def _markdown(r: dict[str, Any]) -> str:
    m, s = r["machine"], r["summary"]
    t, v, proj, c = s["table"], s["cluster_vs_standalone"], s["projection"], r["ceiling"]
    start, end = r["load_average_at_start"], r["load_average_at_end"]
    cores = m["cores"]
    lines = [
        "# Scale-out benchmark",
        "",
        f"Machine: {m['cpu']}, {cores} cores, Python {m['python']}; `python -m bench scaleout`, "
        f"{r['duration_s']:.0f} s. Load average (1, 5, 15 min) {start[0]:.2f} / {start[1]:.2f} / {start[2]:.2f} "
        f"at the start, {end[0]:.2f} / {end[1]:.2f} / {end[2]:.2f} at the end: above {cores}, other work "
        "shared the cores, so every rate below is this shared machine's, and the CPU costs per decision are "
        "the steadier figures.",
        "",
        "The gateway benchmark's server (`bench/gateway.py`: the guard as `guardad serve` runs it, embedded, auth "
        "on, the inspector's history in Redis as deployed) with `GUARDAD_WORKERS` = "
        + ", ".join(str(n) for n in r["processes"])
        + f", driven over REST in a closed loop ({r['concurrency']} sessions with one step in flight each; a "
        "session's steps reach any process). Redis: a private standalone server, and a local Cluster of "
        f"{r['cluster']['masters']} masters and {r['cluster']['nodes'] - r['cluster']['masters']} replicas "
        "(`tests/redis_server.py`). Each configuration is its own server, started once and warmed up; "
        f"{r['rounds']} rounds of {r['saturation_s']} s at saturation, standalone and cluster back to back for "
        "each process count, the order reversed every other round; medians of the rounds.",
        "",
        f"**{cores} cores only**: server processes, the load driver and the Redis nodes (1, or 6 for the "
        "cluster) all share them. 2 processes already compete with the driver and Redis, and 4 oversubscribe "
        "the machine: the decisions/s cannot grow with the processes here, and the rows for 2 and 4 measure "
        "the cost of more processes contending for the same cores (more context switches, fewer window-cache "
        "hits: a session's next step often reaches another process), not scale-out. Scale-out on real hardware "
        "follows from the per-core cost (below), one core per process.",
        "",
        "| processes | Redis | decisions/s | per round | cluster / standalone (paired) | gateway CPU ms per "
        "decision | gateway / driver cores | commands per decision on masters | EVALSHA per decision | "
        "master / replica CPU µs per decision | busiest master / mean | errors / degraded |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for n in r["processes"]:
        for topology in TOPOLOGIES:
            e = t[f"{topology}/{n}"]
            ratio = (
                f"{v[str(n)]['ratio']:.3f} ({v[str(n)]['paired_ratio']:.3f})"
                if topology == "cluster"
                else "—"
            )
            lines.append(
                f"| {n} | {topology} | {e['decisions_per_s']:.0f} | "
                + ", ".join(f"{x:.0f}" for x in e["per_round_decisions_per_s"])
                + f" | {ratio} | {e['gateway_cpu_ms']:.2f} | {e['gateway_cores']:.2f} / {e['driver_cores']:.2f} | "
                f"{e['master_commands']:.1f} | {e['evalsha']:.2f} | {e['master_cpu_us']:.0f} / "
                f"{e['replica_cpu_us']:.0f} | {e['busiest_master_share']:.2f} | {e['errors']} / {e['degraded']} |"
            )
    lines += [
        "",
        "- commands per decision: `INFO commandstats` deltas on every master over the run, divided by the "
        "decisions answered; they count the commands the store's and the inspector's Lua scripts run "
        "(`redis.call`) as well as those clients send (the node's work).",
        "- Redis CPU per decision: `used_cpu_user + used_cpu_sys` deltas (idle time and, in the cluster, the "
        "nodes' gossip included; at these low rates each request is its own read and write, so this is high "
        "next to the ceiling below).",
        "- gateway CPU: every process of the server, over the run.",
        "",
        "Target (issue #17): the cluster within 15% of standalone's decisions/s for the same processes:",
        "",
    ]
    for n in r["processes"]:
        e = v[str(n)]
        verdict = "met" if e["met"] else "**missed**"
        lines.append(
            f"- {n} process(es): {e['ratio']:.3f} of standalone (paired {e['paired_ratio']:.3f}) — {verdict}; "
            f"gateway CPU per decision {e['cpu_ratio']:.2f}× standalone's"
        )
    redis_us = {
        topology: statistics.median(
            t[f"{topology}/{n}"]["master_cpu_us"] + t[f"{topology}/{n}"]["replica_cpu_us"]
            for n in r["processes"]
        )
        for topology in TOPOLOGIES
    }
    lines += [
        "",
        f"On this machine the Redis nodes run on the gateway's cores: the cluster's {r['cluster']['nodes']} nodes "
        f"(the replicas apply every write again) used {redis_us['cluster']:.0f} µs of CPU per decision against "
        f"the standalone node's {redis_us['standalone']:.0f} (medians over the process counts), core time the "
        "gateway and the driver did not get. Where Redis has machines of its own that cost leaves the "
        "gateway's cores; how much of the gap it explains, this machine cannot separate.",
    ]
    lines += ["", "## One node's ceiling", ""]
    lines.append(
        f"A 1-process gateway on a fresh standalone node under `MONITOR` for {c['captured_decisions']} decisions "
        f"({c['captured_decisions_per_s']:.0f}/s); the commands its clients sent, replayed with `redis-cli --pipe` "
        "to empty nodes (copies under their own key prefixes, so every copy takes the scripts' paths the original "
        "took), the session windows, the inspector's per-session history and its per-tenant index apart. A "
        "Redis node runs commands on one thread, so its ceiling is its CPU per decision: 1 s / that figure "
        "(the wall-clock rate on a shared machine is the machine's)."
    )
    lines += [
        "",
        "| part | client requests per decision | commands per decision (with scripts') | node CPU µs per "
        "decision | decisions per node CPU second | replay: requests/s (wall), node CPU share |",
        "|---|---|---|---|---|---|",
    ]
    for name, e in c["parts"].items():
        rp = e["replay"]
        lines.append(
            f"| {name} | {e['requests_per_decision']:.3f} | {e['commands_per_decision']:.2f} | "
            f"{e['node_cpu_us_per_decision']:.1f} | {e['decisions_per_node_cpu_s']:,} | "
            f"{rp['requests_per_s']:,}, {rp['node_cpu_share']:.2f} |"
        )
    lines.append(
        f"| all | {proj['client_requests_per_decision']:.3f} | | {c['node_cpu_us_per_decision']:.1f} | "
        f"{c['decisions_per_node_cpu_s']:,} | |"
    )
    a, aw, o, ow = (
        proj["assumed"],
        proj["assumed_windows_only"],
        proj["optimistic"],
        proj["optimistic_windows_only"],
    )
    lines += [
        "",
        "The replay is fully pipelined, an upper bound: a gateway pipelines only what is in flight at once, "
        "and each round trip costs the node a read and a write more. The live standalone run above is the "
        f"other bound: {t['standalone/1']['master_cpu_us']:.0f} µs of node CPU per decision under the "
        "1-process gateway's real traffic.",
        "",
        "## Projection: 10,000 vehicles at 10 Hz",
        "",
        f"{proj['decisions_per_s']:,.0f} decisions/s. Every figure is from this run; the machine's cores are "
        f"the unit ({m['cpu']}).",
        "",
        f"- **Gateway**: {proj['gateway_cpu_ms_per_decision']:.2f} ms of CPU per decision (1 process, cluster "
        f"mode, the inspector on), i.e. {proj['decisions_per_core_s']:.0f} decisions/s per core. At "
        f"{proj['gateway_utilisation']:.0%} utilisation (the gateway HPA's target): "
        f"**{proj['gateway_cores']} cores** (one process each: `GUARDAD_WORKERS` = cores on a host, or a pod "
        "per core). Perception, if the vehicles send frames, is extra (`bench/results/perception.md`).",
        f"- **Redis operations per decision**: {proj['client_requests_per_decision']:.2f} client requests (the "
        "window's append script; the inspector's record script; a window read for a session's first step "
        f"or a step another process answered last; the index update every batch) and "
        f"{proj['master_commands_per_decision']:.1f} commands executed on the masters (scripts included); the "
        f"windows alone are {proj['window_share_of_node_cpu']:.0%} of the node CPU.",
        f"- **Cluster shards (masters)**, at {proj['shard_utilisation']:.0%} of a node's ceiling (a master's "
        "replica takes over its load in a failover, spikes and resharding need room): assumed ceiling "
        f"{1e6 / a['node_cpu_us_per_decision']:,.0f} decisions/s per node (the live standalone run's "
        f"{a['node_cpu_us_per_decision']:.0f} µs per decision), {a['decisions_per_shard_s']:,} per shard: "
        f"**{a['shards']} shards**, each with a replica ({2 * a['shards']} Redis nodes, a core each); "
        f"{aw['shards']} shards with the inspector's history off or on a Redis of its own "
        "(`GUARDAD_GATEWAY_HISTORY_STORE=off`, or `GUARDAD_GATEWAY_HISTORY_REDIS_URL`). Optimistic (the "
        f"pipelined replay's {o['node_cpu_us_per_decision']:.0f} µs): {o['shards']} shards, "
        f"{ow['shards']} for the windows alone.",
        "- **One tenant's ceiling with the inspector on**: its index of sessions is one key, so one master "
        f"runs every index update of that tenant: about {proj['index_decisions_per_tenant_s']:,} decisions/s "
        "per tenant at the same utilisation (index updates are batched per flush, so this moves with the "
        "batch size). A 100,000 decisions/s fleet under one tenant needs the history off, on a Redis of its "
        "own, or the fleet split into tenants.",
        "",
    ]
    return "\n".join(lines)


def measure_pinned(*, rounds: int = ROUNDS, sat_s: float = SATURATION_S) -> dict[str, Any] | None:
    """The target's comparison with the gateway's core its own: one gateway process pinned to the first core,
    the driver and every Redis node to the second (so the cluster's extra nodes do not take the gateway's
    CPU, as where Redis has machines of its own); standalone and cluster interleaved over ``rounds``.
    None on a machine with fewer than two cores."""
    server_cpus, other_cpus = _cpus()
    if server_cpus is None or other_cpus is None:
        return None
    out: dict[str, Any] = {"load_average_at_start": list(os.getloadavg()), "runs": []}
    with RedisServer() as standalone, RedisClusterServers() as cluster, ExitStack() as servers:
        for node in (standalone, *cluster.servers):
            os.sched_setaffinity(node.pid, other_cpus)
        nodes = {"standalone": [standalone.port], "cluster": cluster.ports}
        urls = {"standalone": standalone.url, "cluster": f"redis://{HOST}:{cluster.ports[0]}/0"}
        gateways: dict[str, _Server] = {}
        for topology in TOPOLOGIES:
            server = _Server(
                "--workers", "1", "--redis-url", urls[topology], "--prefix", PREFIX,
                cpus=server_cpus, log=LOG, env=_env(topology, cluster),
            )  # fmt: skip
            servers.callback(server.stop)
            _run_driver(server, other_cpus, transport="rest", duration_s=WARMUP_S, tag=f"pw{topology[0]}")
            gateways[topology] = server
        for r in range(rounds):
            for topology in TOPOLOGIES if r % 2 == 0 else tuple(reversed(TOPOLOGIES)):
                print(f"scaleout: pinned, round {r + 1}/{rounds}, {topology}", flush=True)
                before = [snapshot(port) for port in nodes[topology]]
                driven = _run_driver(
                    gateways[topology],
                    other_cpus,
                    transport="rest",
                    duration_s=sat_s,
                    tag=f"p{topology[0]}{r}",
                )
                after = [snapshot(port) for port in nodes[topology]]
                run = {"driver": driven, "nodes": [delta(b, a) for b, a in zip(before, after, strict=True)]}
                out["runs"].append(run | {"topology": topology, "round": r})
    out["load_average_at_end"] = list(os.getloadavg())
    per = {t: [_per_decision(x) for x in out["runs"] if x["topology"] == t] for t in TOPOLOGIES}
    paired = [
        c["decisions_per_s"] / s_["decisions_per_s"]
        for s_, c in zip(per["standalone"], per["cluster"], strict=True)
    ]
    out["summary"] = {
        t: {
            "decisions_per_s": _median([x["decisions_per_s"] for x in per[t]], 1),
            "gateway_cpu_ms": _median([x["gateway_cpu_ms"] for x in per[t]]),
        }
        for t in TOPOLOGIES
    } | {"paired_ratio": _median(paired)}
    return out


def _pinned_markdown(p: dict[str, Any] | None) -> str:
    if p is None:
        return ""
    s = p["summary"]
    ratio = s["paired_ratio"]
    verdict = "met" if ratio >= 0.85 else "**missed**"
    load = f"load average {p['load_average_at_start'][0]:.2f} at the start, {p['load_average_at_end'][0]:.2f} at the end"
    return (
        "\n## The gateway's core its own\n\n"
        "One gateway process pinned to the first core; the driver and every Redis node (1, or the cluster's 6) "
        f"pinned to the second, so the cluster's extra nodes do not take the gateway's CPU, as where Redis runs on "
        f"machines of its own ({len(p['runs']) // 2} rounds, standalone and cluster interleaved; {load}).\n\n"
        "| Redis | decisions/s (median) | gateway CPU ms per decision |\n|---|---|---|\n"
        f"| standalone | {s['standalone']['decisions_per_s']} | {s['standalone']['gateway_cpu_ms']} |\n"
        f"| cluster | {s['cluster']['decisions_per_s']} | {s['cluster']['gateway_cpu_ms']} |\n\n"
        f"Target (issue #17), measured this way: the cluster at {ratio} of standalone's decisions/s (paired per "
        f"round) — {verdict}.\n"
    )


def render(out_dir: Path) -> str:
    """The markdown again from ``scaleout.json`` (after a change to the text, without measuring again)."""
    results = json.loads((out_dir / "scaleout.json").read_text())
    markdown = _markdown(results) + _pinned_markdown(results.get("pinned"))
    (out_dir / "scaleout.md").write_text(markdown)
    return markdown


def run(out_dir: Path, *, quick: bool = False) -> dict[str, Any]:
    results = measure(quick=quick, rounds=1 if quick else ROUNDS)
    results["pinned"] = measure_pinned(
        rounds=1 if quick else ROUNDS, sat_s=SATURATION_S * (0.5 if quick else 1)
    )
    write(out_dir, "scaleout", results, _markdown(results) + _pinned_markdown(results["pinned"]))
    return results


def run_pinned(out_dir: Path) -> dict[str, Any]:
    """Only the pinned comparison, into the results already written (the rest kept as measured)."""
    results: dict[str, Any] = json.loads((out_dir / "scaleout.json").read_text())
    results["pinned"] = measure_pinned()
    write(out_dir, "scaleout", results, _markdown(results) + _pinned_markdown(results["pinned"]))
    return results


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.scaleout")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--quick", action="store_true", help="one round, half the durations (a smoke run)")
    parser.add_argument("--render", action="store_true", help="rewrite scaleout.md from scaleout.json")
    parser.add_argument("--pinned", action="store_true", help="measure only the pinned 1-process comparison")
    args = parser.parse_args(argv)
    if args.render:
        print(render(args.out))
    elif args.pinned:
        results = run_pinned(args.out)
        print(_markdown(results) + _pinned_markdown(results["pinned"]))
    else:
        results = run(args.out, quick=args.quick)
        print(_markdown(results) + _pinned_markdown(results["pinned"]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
