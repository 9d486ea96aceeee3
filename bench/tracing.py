"""The cost of tracing: decisions/s at saturation and latency at a fixed load, REST and gRPC, with tracing off
(the default) and on (spans recorded by the span recorder, services/core/span_recorder.py, export off), side by side in one run.

The server and driver are the gateway benchmark's (``bench/gateway.py``: the guard as ``guardad serve`` runs
it, embedded mode, Redis session windows, auth on, the server pinned to one core and the driver to the other).
Both servers run for the whole benchmark (pinned to the same core; the idle one costs nothing) and the
measurements alternate between them over ``ROUNDS`` rounds, in ABBA order, so a loaded machine's drift falls
on both alike; the ratios compare the medians of the rounds. The steps carry a ``traceparent`` in neither
configuration (the common case: with tracing on, each decision is a new trace: the request, logic and
store.append spans, and revision on a violation; the window cache saves the store.read).

    python -m bench tracing        # writes bench/results/tracing.{json,md}
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

from bench.common import Runs, machine, side_by_side, worst_cost, write
from bench.gateway import CONCURRENCY, GRPC_CHANNELS, _cpus, _run_driver, _Server

CONFIGS = ("off", "on")
TRANSPORTS = ("rest", "grpc")
ROUNDS = 6
SATURATION_S = 2.0
OPEN_RATE = 100  # below saturation on a loaded 2-core machine: latency, not queueing
OPEN_S = 2.0
TARGET = 0.03  # tracing with export off may cost at most 3% of the decisions/s (issue #16)
IN_PROCESS_PAIRS = 300  # adjacent off/on blocks, alternating which goes first
IN_PROCESS_DECISIONS = 20  # per block: short, so both blocks of a pair see the machine at one speed


def _server(config: str, url: str, prefix: str, cpus: set[int] | None, log: Path) -> _Server:
    saved = os.environ.get("GUARDAD_TRACING_ENABLED")
    os.environ["GUARDAD_TRACING_ENABLED"] = "true" if config == "on" else "false"
    os.environ.pop("GUARDAD_TRACING_OTLP_ENDPOINT", None)  # export off in both
    try:
        return _Server("--redis-url", url, "--prefix", prefix, cpus=cpus, log=log)
    finally:
        if saved is None:
            os.environ.pop("GUARDAD_TRACING_ENABLED", None)
        else:
            os.environ["GUARDAD_TRACING_ENABLED"] = saved


def measure(*, rounds: int = ROUNDS, quick: bool = False) -> dict[str, Any]:
    from tests.redis_server import delete_prefixed, ensure_redis_url, unique_prefix

    server_cpus, driver_cpus = _cpus()
    scale = 0.5 if quick else 1.0
    url, prefix = ensure_redis_url(), unique_prefix()
    log = Path(tempfile.gettempdir()) / "guardad-bench-tracing-server.log"
    log.write_bytes(b"")
    runs: dict[str, dict[str, list[dict[str, Any]]]] = {
        c: {f"{t}_{kind}": [] for t in TRANSPORTS for kind in ("saturation", "open")} for c in CONFIGS
    }
    results: dict[str, Any] = {
        "machine": machine(),
        "pinned": server_cpus is not None,
        "rounds": rounds,
        "concurrency": CONCURRENCY,
        "grpc_channels": GRPC_CHANNELS,
        "saturation_s": SATURATION_S * scale,
        "open_rate": OPEN_RATE,
        "open_s": OPEN_S * scale,
        "load_average_at_start": os.getloadavg()[0],
    }
    tag = prefix.split("-")[-1].rstrip(":")[:8]
    servers: dict[str, _Server] = {}
    try:
        for config in CONFIGS:
            servers[config] = _server(config, url, prefix, server_cpus, log)
        for config, server in servers.items():  # warm-up: first connections, caches, the first spans
            for t in TRANSPORTS:
                _run_driver(server, driver_cpus, transport=t, duration_s=1.0, tag=f"w{tag}{config}{t}")
        for r in range(rounds):
            order = CONFIGS if r % 2 == 0 else tuple(reversed(CONFIGS))
            for t in TRANSPORTS:
                for config in order:
                    server, name = servers[config], f"{tag}{r}{config}{t}"
                    runs[config][f"{t}_saturation"].append(
                        _run_driver(
                            server, driver_cpus, transport=t, duration_s=SATURATION_S * scale, tag=f"s{name}"
                        )
                    )
                    runs[config][f"{t}_open"].append(
                        _run_driver(
                            server,
                            driver_cpus,
                            transport=t,
                            duration_s=OPEN_S * scale,
                            rate=OPEN_RATE,
                            tag=f"o{name}",
                        )
                    )
        results["server_rss_mb"] = {config: server.rss_mb() for config, server in servers.items()}
        for server in servers.values():  # the in-process measure has the cores to itself
            server.stop()
        servers.clear()
        scaled = max(2, round(IN_PROCESS_PAIRS * scale))
        results["in_process"] = asyncio.run(
            _in_process_cpu(url, prefix, pairs=scaled, decisions=IN_PROCESS_DECISIONS)
        )
    finally:
        for server in servers.values():
            server.stop()
        asyncio.run(delete_prefixed(url, prefix))
    results["runs"] = runs
    results["load_average_at_end"] = os.getloadavg()[0]
    results["summary"] = _summary(runs)
    results["summary"]["in_process_cost"] = results["in_process"]["cost"]
    results["summary"]["in_process_target_met"] = results["in_process"]["cost"] <= TARGET
    return results


async def _in_process_cpu(url: str, prefix: str, *, pairs: int, decisions: int) -> dict[str, Any]:
    """CPU per REST decision with tracing off and on in one process (the gateway's ASGI app called directly:
    no sockets, no uvicorn, one decision at a time): ``pairs`` pairs of adjacent blocks, one off and one on
    (off/on, on/off, ...), each block's thread CPU time over its decisions; the cost is the median over the
    pairs of on / off, so the machine's speed drifting between pairs does not count. Resolves a few per cent
    where the servers' throughput on a shared machine does not; since HTTP parsing is left out, tracing's
    share of it is an upper bound of its share of a served decision."""
    import gc
    import time

    from bench.gateway import API_KEY, VIOLATION_EVERY, step_body
    from services.core import tracing
    from services.core.server import configure_gc
    from services.core.settings import ServerSettings
    from services.gateway.app import build_gateway
    from services.gateway.rest import create_app
    from services.gateway.settings import GatewaySettings
    from services.logic.settings import LogicSettings
    from services.revision.settings import RevisionSettings
    from tests.asgi import asgi_post

    core = await build_gateway(
        GatewaySettings(api_keys=f"{API_KEY}=bench", perception=False),
        LogicSettings(store="redis", redis_url=url, redis_prefix=f"{prefix}inproc:"),
        RevisionSettings(),
    )
    server = ServerSettings()
    app = create_app(server, core)
    headers = [(b"authorization", f"Bearer {API_KEY}".encode()), (b"content-type", b"application/json")]
    seq = 0

    async def decide(session: str) -> None:
        nonlocal seq
        seq += 1
        body = step_body(seq, violation=seq % VIOLATION_EVERY == 0) | {
            "session_id": session,
            "seq": seq,
            "timestamp": seq * 0.1,
        }
        raw = json.dumps(body).encode()
        sent = await asgi_post(app, [raw], [*headers, (b"content-length", str(len(raw)).encode())])
        status = next(m["status"] for m in sent if m["type"] == "http.response.start")
        if status != 200:
            raise RuntimeError(f"in-process decision answered {status}")

    cpu_us: dict[str, list[float]] = {c: [] for c in CONFIGS}
    thresholds = gc.get_threshold()
    try:
        for i in range(decisions):  # warm-up: the windows exist, the caches are filled
            await decide(f"s{i % 32}")
        gc.collect()
        configure_gc(server)  # as a server does once it is built
        for b in range(pairs * 2):
            config = CONFIGS[(b + b // 2) % 2]  # off, on, on, off, off, on, ...
            if config == "on":
                tracing.enable()
            else:
                tracing.shutdown()
            gc.collect()
            started = time.thread_time_ns()
            for i in range(decisions):
                await decide(f"s{i % 32}")
            cpu_us[config].append((time.thread_time_ns() - started) / decisions / 1000.0)
    finally:
        tracing.shutdown()
        gc.unfreeze()
        gc.set_threshold(*thresholds)
        await core.close()
    off, on = (statistics.median(cpu_us[c]) for c in CONFIGS)
    paired = statistics.median(a / b for a, b in zip(cpu_us["on"], cpu_us["off"], strict=True))
    return {
        "pairs": pairs,
        "decisions_per_block": decisions,
        "cpu_us": cpu_us,
        "median_cpu_us": {"off": round(off, 1), "on": round(on, 1)},
        "cost": round(paired - 1.0, 4),
    }


def _summary(runs: Runs) -> dict[str, Any]:
    out: dict[str, Any] = side_by_side(runs, "off", TRANSPORTS)
    out["tracing_cost"], out["tracing_cpu_cost"] = worst_cost(out, "on", "off", TRANSPORTS, "paired_ratio")
    out["tracing_target_met"] = out["tracing_cost"] <= TARGET
    out["tracing_cpu_target_met"] = out["tracing_cpu_cost"] <= TARGET
    return out


def _markdown(r: dict[str, Any]) -> str:
    m, s = r["machine"], r["summary"]
    lines = [
        "# Tracing benchmark",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}. Loopback only. The gateway benchmark's "
        "server (uvicorn + grpc.aio on one loop, embedded mode, Redis session windows, auth on"
        + (", pinned to one core, the driver on the other" if r["pinned"] else "")
        + f"); 1-minute load average {r['load_average_at_start']:.2f} at the start, "
        f"{r['load_average_at_end']:.2f} at the end (above 2: other work shared the cores). Tracing off (the "
        "default: no spans) and on (`GUARDAD_TRACING_ENABLED=true`: GuardAD's span recorder (the OpenTelemetry API, SDK-compatible spans) records 3 spans per "
        "decision (4 on a violation), export off), two servers side by side, measured alternately over "
        f"{r['rounds']} rounds in this one run (ABBA order), medians of the rounds. Saturation: closed loop, "
        f"{r['concurrency']} in flight, {r['saturation_s']} s (gRPC over {r['grpc_channels']} connections); "
        f"fixed load: open loop at {r['open_rate']} requests/s for {r['open_s']} s, latency from the scheduled "
        "send. The paired ratio is the median over rounds of on / off measured back to back.",
        "",
        "| transport | tracing | decisions/s at saturation | ratio to off | paired ratio | per round | "
        f"sat. p99 ms | {r['open_rate']} rps: median / p99 ms | server CPU ms per decision | CPU ratio | errors |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in TRANSPORTS:
        for config in CONFIGS:
            e = s[f"{t}/{config}"]
            lines.append(
                f"| {'REST' if t == 'rest' else 'gRPC unary'} | {config} | {e['decisions_per_s']} | "
                f"{e['ratio_to_off']} | {e['paired_ratio_to_off']} | "
                f"{', '.join(str(x) for x in e['per_round_decisions_per_s'])} | {e['saturation_p99_ms']} | "
                f"{e['open_median_ms']} / {e['open_p99_ms']} | {e['server_cpu_ms_per_decision']} | "
                f"{e['cpu_ratio_to_off']} | {e['errors']} |"
            )
    verdict = "met" if s["tracing_target_met"] else "**missed**"
    lines += [
        "",
        f"Target (issue #16): tracing with export off costs ≤ {TARGET:.0%} of the decisions/s: worst transport "
        f"(paired) {s['tracing_cost']:.1%} — {verdict}. By server CPU per decision (what the throughput of a "
        f"CPU-bound server follows; steadier on a shared machine): worst {s['tracing_cpu_cost']:.1%} — "
        f"{'met' if s['tracing_cpu_target_met'] else '**missed**'}.",
        "",
    ]
    p = r.get("in_process")
    if p is not None:
        cpu = p["median_cpu_us"]
        lines += [
            f"In process (the gateway's ASGI app called directly, one decision at a time, Redis windows, auth on; "
            f"{p['pairs']} pairs of adjacent blocks of {p['decisions_per_block']} decisions, one off and one on, "
            "alternating which goes first; thread CPU per decision; HTTP parsing left out, so this is an upper "
            f"bound of tracing's share): median off {cpu['off']} µs, on {cpu['on']} µs per decision; the median "
            f"over the pairs of on / off: tracing costs **{p['cost']:.1%}** — "
            f"{'met' if s['in_process_target_met'] else '**missed**'} (target ≤ {TARGET:.0%}).",
            "",
        ]
    return "\n".join(lines)


def run(out_dir: Path, *, quick: bool = False) -> dict[str, Any]:
    results = measure(quick=quick)
    write(out_dir, "tracing", results, _markdown(results))
    return results


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.tracing")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--quick", action="store_true", help="half-length measurements (a smoke run)")
    args = parser.parse_args(argv)
    results = run(args.out, quick=args.quick)
    print(_markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
