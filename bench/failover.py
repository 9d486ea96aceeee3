"""Redis failover under load: a master killed while vehicles drive a two-worker gateway over a Redis Cluster or
a Sentinel-managed master (issue #17, item 3).

Each run starts its own topology on free loopback ports (tests/redis_server.py, failure detection shortened to
``NODE_TIMEOUT_MS``) and a gateway process with ``GUARDAD_WORKERS=2`` (bench/gateway.py's server: embedded,
auth on, the inspector off), then drives ``sessions`` vehicles over REST, each sending its steps in order at
a steady rate. After ``warmup_s`` one master is SIGKILLed (optionally after its replica was stopped and
its link dropped for ``lag_s``, so the replica is behind: the writes a failover can lose); the killed node is restarted a second
after the promotion, as a supervisor would. Measured:

- the topology's own failover time (kill -> a replica reports role master) and the answers' recovery (kill ->
  the last degraded answer), degraded answers, 5xx and failed requests;
- every session's window read back after the run and compared with what was sent and answered: steps answered
  not degraded but missing (lost), windows out of order or with content or decisions other than sent and
  answered (corrupted), steps stored though answered degraded;
- each step in flight at the kill, retried until answered not degraded: whether the retry returns the same
  decision as the first answer;
- the steady-state latency before the kill (for the cost of GUARDAD_LOGIC_REDIS_WAIT_REPLICAS).

Windows keep 64 steps (GUARDAD_LOGIC_MAX_N=64) and runs send fewer per session, so every step sent is still in
its window when it is compared.

    python -m bench failover      # every scenario; writes bench/results/failover.{json,md}
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import httpx
import redis

from bench.common import machine, write
from bench.gateway import API_KEY, VIOLATION_EVERY, _Server, step_body
from services.core.domain import Step
from services.logic.core import step_digest
from services.logic.settings import LogicSettings
from services.logic.store import RedisWindowStore, SessionKey
from tests.redis_server import (
    HOST,
    RedisClusterServers,
    RedisSentinelServers,
    RedisServer,
)

TENANT = "bench"
NODE_TIMEOUT_MS = 1000  # cluster-node-timeout / sentinel down-after-milliseconds
WINDOW = 64  # GUARDAD_LOGIC_MAX_N: every step of a run stays in its window
RESTART_AFTER_S = 1.0  # the killed node comes back this long after the promotion
RETRY_EVERY_S = 0.25
# The decision's fields a retry must reproduce (latency and trace id are the request's own).
SAME_FIELDS = ("seq", "action", "base_action", "violation", "revised", "strategy", "violated", "state")

Topology = Literal["cluster", "sentinel"]


@dataclass
class Answer:
    seq: int
    sent: float
    answered: float
    status: int  # 0: no HTTP answer (connection error, timeout)
    degraded: bool = False
    decision: dict[str, Any] | None = None
    error: str = ""


@dataclass
class Vehicle:
    name: str
    sent: dict[int, Step] = field(default_factory=dict)
    answers: list[Answer] = field(default_factory=list)
    in_flight: list[tuple[Answer, list[Answer]]] = field(default_factory=list)  # (first answer, retries)


@dataclass
class Clock:
    killed_at: float | None = None
    promoted_at: float | None = None


def _topology_env(topology: RedisClusterServers | RedisSentinelServers, wait: int) -> dict[str, str]:
    env = {"GUARDAD_LOGIC_MAX_N": str(WINDOW), "GUARDAD_LOGIC_REDIS_WAIT_REPLICAS": str(wait)}
    if isinstance(topology, RedisClusterServers):
        env |= {
            "GUARDAD_LOGIC_REDIS_MODE": "cluster",
            "GUARDAD_LOGIC_REDIS_CLUSTER_NODES": ",".join(topology.nodes),
        }
    else:
        env |= {
            "GUARDAD_LOGIC_REDIS_MODE": "sentinel",
            "GUARDAD_LOGIC_REDIS_SENTINELS": ",".join(topology.sentinels),
            "GUARDAD_LOGIC_REDIS_SENTINEL_SERVICE": topology.SERVICE,
        }
    return env


def _role(port: int) -> str:
    try:
        with redis.Redis(host=HOST, port=port, socket_timeout=0.2, socket_connect_timeout=0.2) as client:
            return str(client.execute_command("ROLE")[0].decode())
    except (redis.RedisError, OSError):
        return "down"


async def _send(http: httpx.AsyncClient, step: Step) -> Answer:
    sent = time.monotonic()
    try:
        r = await http.post("/v1/guard/check", content=step.model_dump_json())
    except httpx.HTTPError as exc:
        return Answer(step.seq, sent, time.monotonic(), 0, error=f"{type(exc).__name__}: {exc}"[:200])
    answered = time.monotonic()
    if r.status_code != 200:
        return Answer(step.seq, sent, answered, r.status_code, error=r.text[:200])
    decision = r.json()
    return Answer(step.seq, sent, answered, 200, bool(decision["degraded"]), decision)


async def _vehicle(
    v: Vehicle,
    http: httpx.AsyncClient,
    clock: Clock,
    *,
    first_at: float,
    interval: float,
    stop: asyncio.Event,
) -> None:
    next_at = first_at
    seq = 0
    while not stop.is_set() and seq < WINDOW - 1:
        await asyncio.sleep(max(0.0, next_at - time.monotonic()))
        next_at += interval
        seq += 1
        step = Step.model_validate(
            {
                "session_id": v.name,
                "seq": seq,
                "timestamp": round(seq * interval, 3),
                **step_body(seq, violation=seq % VIOLATION_EVERY == 0),
            }
        )
        v.sent[seq] = step
        answer = await _send(http, step)
        v.answers.append(answer)
        killed = clock.killed_at
        if killed is not None and answer.sent <= killed < answer.answered:
            # In flight at the kill: retry the same step, as a client would, until it is answered not degraded.
            retries: list[Answer] = []
            deadline = time.monotonic() + 30.0
            while True:
                retry = await _send(http, step)
                retries.append(retry)
                if (retry.status == 200 and not retry.degraded) or time.monotonic() > deadline:
                    break
                await asyncio.sleep(RETRY_EVERY_S)
            v.in_flight.append((answer, retries))
            next_at = max(next_at, time.monotonic())


async def _watch_promotion(candidates: list[int], old: int, clock: Clock) -> None:
    """Poll the replicas' ROLE until one reports master (the topology's own failover time)."""
    while True:
        for port in candidates:
            if port != old and await asyncio.to_thread(_role, port) == "master":
                clock.promoted_at = time.monotonic()
                return
        await asyncio.sleep(0.02)


async def _verify(vehicles: list[Vehicle], store: RedisWindowStore) -> dict[str, Any]:
    lost: list[str] = []
    corrupted: list[str] = []
    stored_degraded = 0
    checked = 0
    for v in vehicles:
        entries = await store.read(SessionKey(TENANT, v.name))
        seqs = [e.seq for e in entries]
        checked += len(seqs)
        # The last answer of each seq (a retried step's final answer is what the client kept).
        final: dict[int, Answer] = {a.seq: a for a in v.answers}
        for first, retries in v.in_flight:
            final[first.seq] = retries[-1]
        firm = {q for q, a in final.items() if a.status == 200 and not a.degraded}
        if seqs != sorted(set(seqs)) or any(q not in v.sent for q in seqs):
            corrupted.append(f"{v.name}: window {seqs} out of order or with steps never sent")
            continue
        for entry in entries:
            step = v.sent[entry.seq]
            if entry.digest != step_digest(step):
                corrupted.append(f"{v.name}: seq {entry.seq} stored with other content")
            answer = final[entry.seq]
            if entry.seq in firm and answer.decision is not None:
                stored = json.loads(entry.decision)
                if any(stored[f] != answer.decision[f] for f in SAME_FIELDS):
                    corrupted.append(f"{v.name}: seq {entry.seq} stored with another decision than answered")
            elif entry.seq not in firm:
                stored_degraded += 1
        lost += [f"{v.name}:{q}" for q in sorted(firm - set(seqs))]
    return {
        "window_steps_checked": checked,
        "lost_steps": len(lost),
        "lost_samples": lost[:20],
        "corrupted_windows": len(corrupted),
        "corrupted_samples": corrupted[:20],
        "stored_though_degraded": stored_degraded,
    }


def _quantile(xs: list[float], q: float) -> float | None:
    if not xs:
        return None
    ordered = sorted(xs)
    return round(ordered[min(len(ordered) - 1, int(q * len(ordered)))] * 1000.0, 2)


async def run_failover(
    topology_kind: Topology,
    *,
    wait_replicas: int = 0,
    sessions: int = 100,
    rate: float = 200.0,
    warmup_s: float = 4.0,
    after_s: float = 4.0,
    lag_s: float = 0.0,
    replicas: int = 1,
) -> dict[str, Any]:
    """One scenario: start the topology and a two-worker gateway, drive it, kill a master, verify.
    ``replicas``: a cluster's replicas per master (the Sentinel set-up always has two)."""
    topology: RedisClusterServers | RedisSentinelServers = (
        RedisClusterServers(node_timeout_ms=NODE_TIMEOUT_MS, replicas=replicas)
        if topology_kind == "cluster"
        else RedisSentinelServers(down_after_ms=NODE_TIMEOUT_MS)
    )
    log = Path(tempfile.gettempdir()) / "guardad-failover-server.log"
    with topology:
        if isinstance(topology, RedisClusterServers):
            victim_port = topology.primaries()[0]
            candidates = topology.replicas_of(victim_port)
            victim = topology.server(victim_port)
            settings = LogicSettings(
                store="redis", redis_mode="cluster", redis_cluster_nodes=tuple(topology.nodes)
            )
        else:
            victim, victim_port = topology.master, topology.master.port
            candidates = [s.port for s in topology.replicas]
            settings = LogicSettings(
                store="redis",
                redis_mode="sentinel",
                redis_sentinels=tuple(topology.sentinels),
                redis_sentinel_service=topology.SERVICE,
            )
        server = _Server(
            "--workers", "2", "--history", "off", "--redis-url", f"redis://{HOST}:{victim_port}/0",
            "--prefix", "guardad:", cpus=None, log=log, env=_topology_env(topology, wait_replicas),
        )  # fmt: skip
        vehicles = [Vehicle(f"car-{i}") for i in range(sessions)]
        clock = Clock()
        stop = asyncio.Event()
        try:
            limits = httpx.Limits(max_connections=sessions * 2, max_keepalive_connections=sessions * 2)
            async with httpx.AsyncClient(
                base_url=f"http://{HOST}:{server.port}",
                headers={"authorization": f"Bearer {API_KEY}", "content-type": "application/json"},
                timeout=5.0,
                limits=limits,
            ) as http:
                start = time.monotonic() + 0.2
                interval = sessions / rate
                tasks = [
                    asyncio.create_task(
                        _vehicle(v, http, clock, first_at=start + i / rate, interval=interval, stop=stop)
                    )
                    for i, v in enumerate(vehicles)
                ]
                await asyncio.sleep(warmup_s)
                lagging_servers: list[RedisServer] = []
                if lag_s > 0:
                    # Every replica of the victim: a failover then promotes one that is behind.
                    lagging_servers = [s for s in topology.servers if s.port in candidates]
                    for lagging in lagging_servers:
                        lagging.pause()
                    # And the link dropped: what the master sends from now on waits in no socket buffer (a
                    # killed process's unsent socket data still reaches a stopped peer on loopback).
                    with redis.Redis(host=HOST, port=victim_port, socket_timeout=2.0) as master:
                        master.execute_command("CLIENT", "KILL", "TYPE", "replica")
                    await asyncio.sleep(lag_s)
                clock.killed_at = time.monotonic()
                victim.kill()
                for lagging in lagging_servers:
                    lagging.resume()
                await asyncio.wait_for(_watch_promotion(candidates, victim_port, clock), 60.0)
                await asyncio.sleep(RESTART_AFTER_S)
                victim.start()  # rejoins as a replica of the new master
                await asyncio.sleep(after_s)
                stop.set()
                await asyncio.wait_for(asyncio.gather(*tasks), 60.0)
        finally:
            stop.set()
            server.stop()
        store = RedisWindowStore.from_topology(settings.redis_topology, timeout_s=2.0)
        try:
            verified = await _verify(vehicles, store)
        finally:
            await store.close()
    summary = _summarise(topology_kind, wait_replicas, lag_s, sessions, rate, vehicles, clock, verified)
    return {**summary, "replicas_per_master": len(candidates)}


def _summarise(
    kind: Topology,
    wait: int,
    lag_s: float,
    sessions: int,
    rate: float,
    vehicles: list[Vehicle],
    clock: Clock,
    verified: dict[str, Any],
) -> dict[str, Any]:
    assert clock.killed_at is not None and clock.promoted_at is not None
    killed = clock.killed_at
    answers = [a for v in vehicles for a in v.answers]
    retries = [r for v in vehicles for _, rs in v.in_flight for r in rs]
    everything = answers + retries
    degraded_after = [a for a in everything if a.degraded and a.answered >= killed]
    last_degraded = max((a.answered for a in degraded_after), default=killed)
    steady = [a.answered - a.sent for a in answers if a.answered < killed - lag_s and a.status == 200]
    same = {"first_not_degraded": [0, 0], "first_degraded": [0, 0]}  # [same decision, retried]
    for v in vehicles:
        for first, rs in v.in_flight:
            final = rs[-1]
            if first.decision is None or final.decision is None or final.degraded:
                continue
            bucket = same["first_degraded" if first.degraded else "first_not_degraded"]
            bucket[1] += 1
            bucket[0] += all(first.decision[f] == final.decision[f] for f in SAME_FIELDS)
    return {
        "topology": kind,
        "wait_replicas": wait,
        "replica_lag_s": lag_s,
        "sessions": sessions,
        "offered_rps": rate,
        "requests": len(everything),
        "status_5xx": sum(1 for a in everything if a.status >= 500),
        "failed_requests": sum(1 for a in everything if a.status != 200),
        "failure_samples": [f"{a.status} {a.error}" for a in everything if a.status != 200][:10],
        "degraded_before_kill": sum(1 for a in answers if a.degraded and a.answered < killed - lag_s),
        "degraded_after_kill": len(degraded_after),
        "sessions_degraded": sum(
            1 for v in vehicles if any(a.degraded and a.answered >= killed for a in v.answers)
        ),
        "failover_s": round(clock.promoted_at - killed, 2),
        "recovered_s": round(last_degraded - killed, 2),
        "recovered_after_failover_s": round(last_degraded - clock.promoted_at, 2),
        "in_flight_at_kill": sum(len(v.in_flight) for v in vehicles),
        "retry_same_decision": {k: {"same": s, "of": n} for k, (s, n) in same.items()},
        "steady_median_ms": _quantile(steady, 0.5),
        "steady_p99_ms": _quantile(steady, 0.99),
        **verified,
    }


# Scaled down from the 100 sessions at 200 steps/s: on this 2-core machine, shared with other work,
# that load alone queued decisions for over a second before any fault.
SESSIONS = 50
RATE = 100.0
# (topology, WAIT replicas, lag s, a cluster's replicas per master). With one replica per master, the replica
# promoted has none of its own until the old master rejoins, so WAIT 1 answers degraded until then; with two,
# the promoted one still has a replica.
SCENARIOS: tuple[tuple[Topology, int, float, int], ...] = (
    ("cluster", 0, 0.0, 1),
    ("cluster", 1, 0.0, 1),
    ("cluster", 0, 1.0, 1),
    ("cluster", 1, 1.0, 1),
    ("cluster", 1, 0.0, 2),
    ("cluster", 1, 1.0, 2),
    ("sentinel", 0, 0.0, 2),
    ("sentinel", 1, 0.0, 2),
)


def _markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    rows = []
    for s in r["scenarios"]:
        same = s["retry_same_decision"]
        rows.append(
            f"| {s['topology']} | {_replicas(s)} | {s['wait_replicas']} | "
            f"{s['replica_lag_s']:g} | {s['requests']} | "
            f"{s['status_5xx']} | {s['failed_requests']} | {s['failover_s']} | {s['recovered_s']} "
            f"({s['recovered_after_failover_s']:+}) | {s['degraded_after_kill']} ({s['sessions_degraded']}) | "
            f"{s['lost_steps']} | {s['corrupted_windows']} | {s['stored_though_degraded']} | "
            f"{same['first_not_degraded']['same']}/{same['first_not_degraded']['of']}, "
            f"{same['first_degraded']['same']}/{same['first_degraded']['of']} | "
            f"{s['steady_median_ms']} / {s['steady_p99_ms']} |"
        )
    return (
        "# Redis failover under load\n\n"
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, shared with other work (load average "
        f"{r['load_average_at_start']:.1f} at the start, {r['load_average_at_end']:.1f} at the end). "
        f"`python -m bench failover` (bench/failover.py): a gateway with two worker processes (GUARDAD_WORKERS=2, "
        f"embedded, auth on, inspector off) driven over REST by {r['sessions']} sessions at {r['rate']:g} steps/s "
        "in all (scaled down from the issue's 100 sessions at 200 steps/s, which this machine could not serve "
        "in time even before a fault), each session's steps in order. After 4 s one master is SIGKILLed; the "
        f"topologies detect it after {NODE_TIMEOUT_MS} ms (cluster-node-timeout, sentinel "
        "down-after-milliseconds); the killed node is restarted 1 s after the promotion and rejoins as a "
        "replica. 'lag' stops the master's replicas (SIGSTOP) and drops their replication links (CLIENT KILL "
        "TYPE replica) for that long before the kill, and resumes them with the kill: the replicas are behind, "
        "as behind a partition, and the writes it missed are what a failover loses. The run shared the "
        "machine with other work (the load averages above), so its latencies are the loaded machine's.\n\n"
        "| topology | replicas per master | WAIT replicas | lag s | requests | 5xx | failed | failover s | "
        "recovered s (after failover) | degraded after kill (sessions) | lost steps | corrupted windows | "
        "stored though degraded | retry same decision (first answer not degraded; degraded) | steady median "
        "/ p99 ms |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        "- failover: kill -> a replica reports role master; recovered: kill -> the last degraded answer "
        "(target: within the failover time + 1 s).\n"
        "- lost steps: answered not degraded, but missing from the window read back after the run (every "
        "window is compared with what was sent and answered: order, content digest, stored decision).\n"
        "- retry: each step in flight at the kill, sent again until answered not degraded; 'same' compares "
        "the decision (action, violation, constraints, Ẑ_t) with the first answer. A first answer that was "
        "degraded was decided without history, so a retry decided with it may differ.\n"
        "- steady latency: the driver's, before the kill (before the lag where there is one), on a loaded "
        "machine: compare the WAIT rows with the rows above them, and the store-level cost below.\n\n"
        "WAIT's cost at the store (sequential appends on the same cluster and Sentinel set-up, the two settings "
        "interleaved in blocks so machine noise falls on both):\n\n"
        "| topology | WAIT 0 median / p99 µs | WAIT 1 median / p99 µs |\n|---|---|---|\n"
        + "\n".join(
            f"| {k} | {v['wait_0']['median_us']} / {v['wait_0']['p99_us']} | "
            f"{v['wait_1']['median_us']} / {v['wait_1']['p99_us']} |"
            for k, v in r["store_cost"].items()
        )
        + "\n"
    )


async def store_cost(
    topology: RedisClusterServers | RedisSentinelServers, rounds: int = 10, per: int = 200
) -> dict[str, Any]:
    """Sequential append latency with and without WAIT 1, interleaved blocks on the same topology."""
    from bench.common import summary_us
    from services.logic.store import StoredStep

    samples: dict[int, list[int]] = {0: [], 1: []}
    stores = {
        w: RedisWindowStore.from_topology(
            topology.topology, timeout_s=2.0, wait_replicas=w, wait_timeout_s=1.0
        )
        for w in (0, 1)
    }
    record = b"r" * 600  # about a stored step's size
    try:
        for r in range(rounds):
            for w, store in stores.items():
                key = SessionKey("cost", f"w{w}-{r}")
                for seq in range(1, per + 1):
                    started = time.perf_counter_ns()
                    await store.append(
                        key,
                        StoredStep(seq, f"d{seq}", record, b"{}"),
                        expected_last_seq=seq - 1 or None,
                        max_len=8,
                        ttl_s=60.0,
                    )
                    samples[w].append(time.perf_counter_ns() - started)
                await store.reset(key)
    finally:
        for store in stores.values():
            await store.close()
    return {f"wait_{w}": summary_us(s) for w, s in samples.items()}


async def _store_costs() -> dict[str, Any]:
    out = {}
    with RedisClusterServers() as cluster:
        out["cluster"] = await store_cost(cluster)
    with RedisSentinelServers() as sentinel:
        out["sentinel"] = await store_cost(sentinel)
    return out


Scenario = tuple[Topology, int, float, int]


def _replicas(s: dict[str, Any]) -> int:
    # Rows measured before the count was recorded: the cluster had one replica per master, Sentinel two.
    return int(s.get("replicas_per_master", 2 if s["topology"] == "sentinel" else 1))


def _key(s: dict[str, Any]) -> Scenario:
    return (s["topology"], s["wait_replicas"], s["replica_lag_s"], _replicas(s))


def run(out_dir: Path, only: Sequence[Scenario] | None = None) -> None:
    """Every scenario (or only those of ``only``, which then replace their rows in the results already
    written, the others kept as they were measured); each row notes the load average it ran under."""
    import os

    previous = out_dir / "failover.json"
    kept: list[dict[str, Any]] = []
    if only is not None and previous.is_file():
        kept = [s for s in json.loads(previous.read_text())["scenarios"] if _key(s) not in set(only)]
    results: dict[str, Any] = {
        "machine": machine(),
        "sessions": SESSIONS,
        "rate": RATE,
        "load_average_at_start": os.getloadavg()[0],
        "scenarios": [],
    }
    partial = out_dir / "failover.partial.json"
    measured: dict[Scenario, dict[str, Any]] = {}
    for kind, wait, lag, replicas in only if only is not None else SCENARIOS:
        print(f"failover: {kind} ({replicas} replicas), WAIT {wait}, lag {lag} s", flush=True)
        load = os.getloadavg()[0]
        row = asyncio.run(
            run_failover(kind, wait_replicas=wait, lag_s=lag, replicas=replicas, sessions=SESSIONS, rate=RATE)
        )
        measured[(kind, wait, lag, replicas)] = {**row, "load_average": round(load, 2)}
        results["scenarios"] = [*kept, *measured.values()]
        partial.write_text(json.dumps(results, indent=2) + "\n")  # a later failure keeps what was measured
    order = {k: i for i, k in enumerate(SCENARIOS)}
    results["scenarios"].sort(key=lambda s: order.get(_key(s), len(order)))
    results["store_cost"] = (
        json.loads(previous.read_text())["store_cost"] if kept else asyncio.run(_store_costs())
    )
    results["load_average_at_end"] = os.getloadavg()[0]
    write(out_dir, "failover", results, _markdown(results))
    partial.unlink(missing_ok=True)


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(prog="python -m bench.failover")
    parser.add_argument(
        "--scenario",
        action="append",
        metavar="TOPOLOGY:WAIT:LAG:REPLICAS",
        help="run only this scenario (repeatable; e.g. cluster:1:0:2), replacing its row in the results",
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    args = parser.parse_args()
    only: list[Scenario] | None = None
    if args.scenario:
        only = []
        for text in args.scenario:
            kind, wait, lag, replicas = text.split(":")
            if kind not in ("cluster", "sentinel"):
                parser.error(f"topology {kind!r}: cluster or sentinel")
            only.append((kind, int(wait), float(lag), int(replicas)))
    run(args.out, only)


if __name__ == "__main__":
    main()
