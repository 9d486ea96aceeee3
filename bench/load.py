"""Load and soak driver built on the project's async client (``guardad_client.AsyncGuardClient``).

Many sessions, each a vehicle sending its steps in order at a steady rate, half over REST and half over gRPC,
against a gateway started here in its own process (embedded mode, session windows in the machine's Redis under
a unique prefix, deleted afterwards) — loopback only, bounded in time and count. Afterwards each session's
window is read back from the logic's store (``LogicCore.window``) and checked against what was sent: the
newest steps, every one present, in order, with the content that was sent (step digest) and its own decision.
The server's RSS is sampled throughout.

    python -m bench.load                 # 20 s at 200 steps/s over 100 sessions
    python -m bench.load --soak 300      # the soak: 5 minutes; writes bench/results/soak.{json,md}
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.common import machine, write
from bench.gateway import API_KEY, VIOLATION_EVERY, _Server, step_body
from guardad_client import AsyncGuardClient
from services.core.domain import Step
from services.core.errors import GuardError
from services.logic.core import LogicCore, step_digest
from services.logic.settings import LogicSettings
from services.logic.store import SessionKey

TENANT = "bench"
RSS_GROWTH_LIMIT_MB = 64.0


@dataclass
class SessionLog:
    name: str
    transport: str
    sent: list[Step] = field(default_factory=list)
    answered: list[int] = field(default_factory=list)  # the seq of each decision, in arrival order
    errors: list[str] = field(default_factory=list)
    degraded: int = 0
    degraded_seqs: set[int] = field(default_factory=set)
    latencies: list[float] = field(default_factory=list)


async def _session(
    log: SessionLog, client: AsyncGuardClient, rate: float, start: float, stop_at: float, max_steps: int
) -> None:
    interval = 1.0 / rate
    seq = 0
    while seq < max_steps:
        at = start + seq * interval
        if at >= stop_at:
            break
        await asyncio.sleep(max(0.0, at - time.perf_counter()))
        seq += 1
        step = Step.model_validate(
            {
                "session_id": log.name,
                "seq": seq,
                "timestamp": round(seq * interval, 3),
                **step_body(seq, violation=seq % VIOLATION_EVERY == 0),
            }
        )
        log.sent.append(step)
        try:
            decision = await client.check(step)
        except GuardError as exc:
            log.errors.append(f"{type(exc).__name__}: {exc.message}"[:200])
            continue
        log.latencies.append(time.perf_counter() - at)
        log.answered.append(decision.seq)
        log.degraded += decision.degraded
        if decision.degraded:
            log.degraded_seqs.add(decision.seq)
        if decision.session_id != log.name:
            log.errors.append(f"decision for session {decision.session_id!r}")


async def _sample_rss(server: _Server, samples: list[tuple[float, float]], stop: asyncio.Event) -> None:
    started = time.perf_counter()
    while not stop.is_set():
        samples.append((round(time.perf_counter() - started, 1), server.rss_mb()))
        try:
            await asyncio.wait_for(stop.wait(), 2.0)
        except TimeoutError:
            pass


async def _verify(logs: list[SessionLog], url: str, prefix: str) -> dict[str, Any]:
    """Each session's window against what was sent: the newest steps, none lost, in order, same content."""
    core = LogicCore.from_settings(LogicSettings(store="redis", redis_url=url, redis_prefix=prefix))
    problems: list[str] = []
    checked = 0
    try:
        length = core.settings.window_length
        for log in logs:
            # A degraded answer (the store timed out) may or may not have been stored; every other answered
            # step must be there, in order, with the content sent.
            answered = {s.seq: s for s in log.sent if s.seq in set(log.answered)}
            window = await core.window(TENANT, log.name)
            stored = await core.store.read(SessionKey(TENANT, log.name))
            seqs = [e.seq for e in window]
            firm = [q for q in answered if q not in log.degraded_seqs]
            required = [q for q in firm if seqs and q >= seqs[0]] or firm[-1:]
            if seqs != sorted(set(seqs)) or any(q not in answered for q in seqs):
                problems.append(f"{log.name}: window seqs {seqs} not a subsequence of the answered steps")
                continue
            if missing := [q for q in required if q not in seqs]:
                problems.append(f"{log.name}: answered steps {missing} missing from the window {seqs}")
            if len(seqs) < min(length, len(firm)):
                problems.append(f"{log.name}: window {seqs} shorter than {length}")
            for entry, raw in zip(window, stored, strict=True):
                step = answered[entry.seq]
                if raw.digest != step_digest(step):
                    problems.append(f"{log.name}: seq {step.seq} stored with other content")
                if entry.decision.seq != step.seq or entry.timestamp != step.timestamp:
                    problems.append(f"{log.name}: seq {step.seq} stored with decision {entry.decision.seq}")
            if log.answered != sorted(log.answered) or len(set(log.answered)) != len(log.answered):
                problems.append(f"{log.name}: decisions out of order or repeated")
            checked += len(seqs)
    finally:
        await core.close()
    return {"window_steps_checked": checked, "problems": problems[:50], "problem_count": len(problems)}


async def run_load(
    *,
    duration_s: float,
    rate: float,
    sessions: int,
    max_steps: int | None = None,
    transports: tuple[str, ...] = ("rest", "grpc"),
) -> dict[str, Any]:
    """Drive a fresh gateway process for ``duration_s`` at ``rate`` steps/s over ``sessions`` sessions."""
    import tempfile

    from tests.redis_server import delete_prefixed, ensure_redis_url, unique_prefix

    url, prefix = ensure_redis_url(), unique_prefix()
    log_file = Path(tempfile.gettempdir()) / "guardad-load-server.log"
    server = _Server("--redis-url", url, "--prefix", prefix, cpus=None, log=log_file)
    per_session = rate / sessions
    cap = max_steps if max_steps is not None else int(duration_s * per_session) + 1
    logs = [SessionLog(f"load-{i}", transports[i % len(transports)]) for i in range(sessions)]
    rss: list[tuple[float, float]] = []
    try:
        clients = {
            t: AsyncGuardClient(
                f"http://127.0.0.1:{server.port}",
                api_key=API_KEY,
                transport="grpc" if t == "grpc" else "rest",
                grpc_target=f"127.0.0.1:{server.grpc_port}",
                timeout_s=5.0,
                retries=0,  # every failure is counted; none is hidden by a retry
            )
            for t in transports
        }
        stop = asyncio.Event()
        sampler = asyncio.create_task(_sample_rss(server, rss, stop))
        started = time.perf_counter()
        driver_cpu0 = time.process_time()
        stop_at = started + duration_s
        try:
            await asyncio.wait_for(
                asyncio.gather(
                    *(
                        _session(log, clients[log.transport], per_session, started + i / rate, stop_at, cap)
                        for i, log in enumerate(logs)
                    )
                ),
                duration_s + 30.0,
            )
        finally:
            elapsed = time.perf_counter() - started
            driver_cpu = (time.process_time() - driver_cpu0) / elapsed
            stop.set()
            await sampler
            for client in clients.values():
                await client.aclose()
        rss.append((round(elapsed, 1), server.rss_mb()))
        server_side = _server_quantiles(await asyncio.to_thread(_scrape, server.port))
        verified = await _verify(logs, url, prefix)
    finally:
        server.stop()
        await delete_prefixed(url, prefix)
    latencies = sorted(x for log in logs for x in log.latencies)
    errors = [e for log in logs for e in log.errors]
    warm = [mb for t, mb in rss if t >= min(30.0, duration_s * 0.2)] or [rss[-1][1]]
    return {
        "duration_s": round(elapsed, 1),
        "offered_rps": rate,
        "sessions": sessions,
        "transports": list(transports),
        "steps_sent": sum(len(log.sent) for log in logs),
        "decisions": len(latencies),
        "achieved_rps": round(len(latencies) / elapsed, 1),
        "median_ms": round(latencies[len(latencies) // 2] * 1000, 2) if latencies else None,
        "p99_ms": round(latencies[int(0.99 * (len(latencies) - 1))] * 1000, 2) if latencies else None,
        "max_ms": round(latencies[-1] * 1000, 2) if latencies else None,
        # The same decisions timed inside the server (guardad_request_seconds, so bucket bounds), and how busy
        # the driver was: driver-side tails that the server does not show are the driver's own queueing.
        "server_side_ms": server_side,
        "driver_cpu": round(driver_cpu, 2),
        "errors": len(errors),
        "error_samples": errors[:10],
        "degraded": sum(log.degraded for log in logs),
        "rss_mb": {
            "first": rss[0][1],
            "after_warmup": warm[0],
            "peak": max(mb for _, mb in rss),
            "last": rss[-1][1],
        },
        "rss_growth_after_warmup_mb": round(max(warm) - warm[0], 1),
        "rss_samples": rss,
        **verified,
    }


def _scrape(port: int) -> str:
    import urllib.request

    with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5.0) as r:
        text: str = r.read().decode()
    return text


def _server_quantiles(metrics: str) -> dict[str, float | None]:
    """Median and p99 of the check requests as the server timed them: the upper bound (ms) of the histogram
    bucket each quantile falls in (all transports and statuses together)."""
    buckets: dict[float, float] = {}
    for line in metrics.splitlines():
        if not line.startswith("guardad_request_seconds_bucket{") or "heck" not in line.split("}")[0]:
            continue
        labels, value = line.rsplit(" ", 1)
        le = labels.split('le="', 1)[1].split('"', 1)[0]
        bound = float("inf") if le == "+Inf" else float(le)
        buckets[bound] = buckets.get(bound, 0.0) + float(value)
    bounds = sorted(buckets)
    total = buckets[bounds[-1]] if bounds else 0.0

    def quantile(q: float) -> float | None:
        for b in bounds:
            if total and buckets[b] >= q * total:
                return None if b == float("inf") else round(b * 1000.0, 3)
        return None

    return {"median_le": quantile(0.5), "p99_le": quantile(0.99), "count": total}


def passed(result: dict[str, Any]) -> bool:
    return bool(
        result["errors"] == 0
        and result["problem_count"] == 0
        and result["decisions"] == result["steps_sent"]
        and result["rss_growth_after_warmup_mb"] <= RSS_GROWTH_LIMIT_MB
    )


def _markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    return (
        "# Soak\n\n"
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}. One gateway process (embedded, windows in "
        f"Redis, auth on), driven over loopback by `bench/load.py` (the project's async client, no retries): "
        f"{r['sessions']} sessions, half REST and half gRPC, {r['offered_rps']} steps/s in all for "
        f"{r['duration_s']} s.\n\n"
        "| steps sent | decisions | achieved/s | median ms | p99 ms | max ms | errors | degraded | "
        "window steps verified | window problems | RSS MB first / after warm-up / peak / last | growth MB |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|\n"
        f"| {r['steps_sent']} | {r['decisions']} | {r['achieved_rps']} | {r['median_ms']} | {r['p99_ms']} | "
        f"{r['max_ms']} | {r['errors']} | {r['degraded']} | {r['window_steps_checked']} | {r['problem_count']} | "
        f"{r['rss_mb']['first']} / {r['rss_mb']['after_warmup']} / {r['rss_mb']['peak']} / {r['rss_mb']['last']} | "
        f"{r['rss_growth_after_warmup_mb']} |\n\n"
        "Latency above is the driver's, from each step's scheduled send. Inside the server (guardad_request_seconds, "
        f"bucket bounds) the median was ≤ {r['server_side_ms']['median_le']} ms and p99 ≤ "
        f"{r['server_side_ms']['p99_le']} ms; the driver process was busy {r['driver_cpu']:.0%} of the time "
        "(a driver-side tail the server does not show is the driver's own queueing).\n\n"
        f"Verdict: {'passed' if r['passed'] else '**failed**'} (0 errors, every decision answered, every "
        "session's window equal to the newest steps sent, in order and with the content sent, RSS growth after "
        f"warm-up ≤ {RSS_GROWTH_LIMIT_MB:.0f} MB).\n"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.load", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--soak", type=float, metavar="SECONDS", help="soak for this long; writes soak.{json,md}"
    )
    parser.add_argument("--duration", type=float, default=20.0)
    parser.add_argument("--rate", type=float, default=200.0, help="steps/s over all sessions")
    parser.add_argument("--sessions", type=int, default=100)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    args = parser.parse_args(argv)
    duration = args.soak if args.soak else args.duration
    result = asyncio.run(run_load(duration_s=duration, rate=args.rate, sessions=args.sessions))
    result["machine"] = machine()
    result["passed"] = passed(result)
    md = _markdown(result)
    if args.soak:
        write(args.out, "soak", result, md)
    print(md)
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
