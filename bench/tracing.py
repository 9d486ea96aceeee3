"""The cost of tracing: decisions/s at saturation and latency at a fixed load, REST and gRPC, with tracing off
(the default) and on (spans recorded by the OpenTelemetry SDK, export off), side by side in one run.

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
import os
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
        for config, server in servers.items():  # warm-up: first connections, caches, the SDK's first spans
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
    finally:
        for server in servers.values():
            server.stop()
        asyncio.run(delete_prefixed(url, prefix))
    results["runs"] = runs
    results["load_average_at_end"] = os.getloadavg()[0]
    results["summary"] = _summary(runs)
    return results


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
        "default: no spans) and on (`GUARDAD_TRACING_ENABLED=true`: the OpenTelemetry SDK records 3 spans per "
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
