"""The cost of TLS: decisions/s at saturation and latency at a fixed load, REST and gRPC, with the gateway's
ports in plaintext (the baseline), TLS and mutual TLS, side by side in one run.

The server and driver are the gateway benchmark's (``bench/gateway.py``: the guard as ``guardad serve`` runs
it, pinned to one core, Redis session windows, the driver on the other core, keep-alive connections); only the
ports' security changes between the configurations, whose certificates (ECDSA P-256, a CA made at run time)
the driver trusts and presents. The configurations are interleaved over ``ROUNDS`` rounds (each starts its
own server), so a shared machine's drift spreads over all of them; the ratios compare the medians of the
rounds. Connections are kept alive, as vehicles keep theirs: the handshake is paid once per connection, the
cost measured is the record layer's on every request.

    python -m bench tls        # writes bench/results/tls.{json,md}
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

CONFIGS = ("plaintext", "tls", "mtls")
TRANSPORTS = ("rest", "grpc")
ROUNDS = 3
SATURATION_S = 3.0
OPEN_RATE = 100  # below saturation on a loaded 2-core machine: latency, not queueing
OPEN_S = 3.0
TARGET = 0.10  # TLS may cost at most 10% of the decisions/s (issue #16)


def _certificates(directory: Path) -> dict[str, Path]:
    from tests.tls_certs import Authority

    ca = Authority(directory, "bench")
    server, client = ca.issue("server"), ca.issue("driver", client=True)
    return {
        "ca": ca.cert_file,
        "cert": server.cert,
        "key": server.key,
        "client_cert": client.cert,
        "client_key": client.key,
    }


def _server(
    config: str, pem: dict[str, Path], url: str, prefix: str, cpus: set[int] | None, log: Path
) -> _Server:
    args = ["--redis-url", url, "--prefix", prefix]
    if config == "plaintext":
        return _Server(*args, cpus=cpus, log=log)
    args += ["--tls-cert", str(pem["cert"]), "--tls-key", str(pem["key"])]
    if config == "tls":
        return _Server(*args, cpus=cpus, log=log, ca=pem["ca"])
    args += ["--tls-client-ca", str(pem["ca"])]
    return _Server(*args, cpus=cpus, log=log, ca=pem["ca"], client=(pem["client_cert"], pem["client_key"]))


def _tls_spec(config: str, pem: dict[str, Path]) -> dict[str, str]:
    if config == "plaintext":
        return {}
    spec = {"tls_ca": str(pem["ca"])}
    if config == "mtls":
        spec |= {"tls_cert": str(pem["client_cert"]), "tls_key": str(pem["client_key"])}
    return spec


def measure(*, rounds: int = ROUNDS, quick: bool = False) -> dict[str, Any]:
    from tests.redis_server import delete_prefixed, ensure_redis_url, unique_prefix

    server_cpus, driver_cpus = _cpus()
    scale = 0.5 if quick else 1.0
    url, prefix = ensure_redis_url(), unique_prefix()
    log = Path(tempfile.gettempdir()) / "guardad-bench-tls-server.log"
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
    with tempfile.TemporaryDirectory() as directory:
        pem = _certificates(Path(directory))
        try:
            for r in range(rounds):
                order = CONFIGS if r % 2 == 0 else tuple(reversed(CONFIGS))
                for config in order:
                    server = _server(config, pem, url, prefix, server_cpus, log)
                    spec = _tls_spec(config, pem)
                    try:
                        for t in TRANSPORTS:
                            name = f"{tag}{r}{config[0]}{t}"
                            _run_driver(
                                server, driver_cpus, transport=t, duration_s=0.5, tag=f"w{name}", **spec
                            )
                            runs[config][f"{t}_saturation"].append(
                                _run_driver(
                                    server,
                                    driver_cpus,
                                    transport=t,
                                    duration_s=SATURATION_S * scale,
                                    tag=f"s{name}",
                                    **spec,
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
                                    **spec,
                                )
                            )
                    finally:
                        server.stop()
        finally:
            asyncio.run(delete_prefixed(url, prefix))
    results["runs"] = runs
    results["load_average_at_end"] = os.getloadavg()[0]
    results["summary"] = _summary(runs)
    return results


def _summary(runs: Runs) -> dict[str, Any]:
    out: dict[str, Any] = side_by_side(runs, "plaintext", TRANSPORTS)
    out["tls_cost"], out["tls_cpu_cost"] = worst_cost(out, "tls", "plaintext", TRANSPORTS, "ratio")
    out["tls_target_met"] = out["tls_cost"] <= TARGET
    out["tls_cpu_target_met"] = out["tls_cpu_cost"] <= TARGET
    return out


def _markdown(r: dict[str, Any]) -> str:
    m, s = r["machine"], r["summary"]
    lines = [
        "# TLS benchmark",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}. Loopback only. The gateway benchmark's "
        "server (uvicorn + grpc.aio on one loop, embedded mode, Redis session windows, auth on"
        + (", pinned to one core, the driver on the other" if r["pinned"] else "")
        + f"); 1-minute load average {r['load_average_at_start']:.2f} at the start, "
        f"{r['load_average_at_end']:.2f} at the end (above 2: other work shared the cores). Plaintext (the "
        "baseline), TLS and mutual TLS on the same ports, interleaved over "
        f"{r['rounds']} rounds in this one run (a server each), medians of the rounds. Saturation: closed loop, "
        f"{r['concurrency']} in flight, {r['saturation_s']} s (gRPC over {r['grpc_channels']} connections); "
        f"fixed load: open loop at {r['open_rate']} requests/s for {r['open_s']} s, latency from the scheduled "
        "send. Connections are kept alive (the handshake once per connection); ECDSA P-256 certificates.",
        "",
        "| transport | ports | decisions/s at saturation | ratio to plaintext | per round | sat. p99 ms | "
        f"{r['open_rate']} rps: median / p99 ms | server CPU ms per decision | CPU ratio | errors |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in TRANSPORTS:
        for config in CONFIGS:
            e = s[f"{t}/{config}"]
            lines.append(
                f"| {'REST' if t == 'rest' else 'gRPC unary'} | {config} | {e['decisions_per_s']} | "
                f"{e['ratio_to_plaintext']} | {', '.join(str(x) for x in e['per_round_decisions_per_s'])} | "
                f"{e['saturation_p99_ms']} | {e['open_median_ms']} / {e['open_p99_ms']} | "
                f"{e['server_cpu_ms_per_decision']} | {e['cpu_ratio_to_plaintext']} | {e['errors']} |"
            )
    verdict = "met" if s["tls_target_met"] else "**missed**"
    lines += [
        "",
        f"Target (issue #16): TLS costs ≤ {TARGET:.0%} of the decisions/s: worst transport "
        f"{s['tls_cost']:.1%} — {verdict}. By server CPU per decision (what the throughput of a CPU-bound "
        f"server follows; steadier on a shared machine): worst {s['tls_cpu_cost']:.1%} — "
        f"{'met' if s['tls_cpu_target_met'] else '**missed**'}.",
        "",
    ]
    return "\n".join(lines)


def run(out_dir: Path, *, quick: bool = False) -> dict[str, Any]:
    results = measure(quick=quick)
    write(out_dir, "tls", results, _markdown(results))
    return results


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.tls")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--quick", action="store_true", help="half the durations (a smoke run)")
    args = parser.parse_args(argv)
    print(_markdown(run(args.out, quick=args.quick)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
