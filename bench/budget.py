"""The per-stage CPU budget of one decision: how many microseconds of server CPU each stage takes, on REST,
gRPC unary and gRPC StreamSession, with Redis, auth and the inspector on (the gateway benchmark's workload).

A deterministic measure, not a sampling profile: the server process (started as the gateway benchmark starts
it, pinned to one core) has each stage's entry points wrapped with a CPU clock (``time.thread_time_ns``).
A coroutine is timed per resumption (each ``send`` into it), so the time it spends suspended on Redis or
the network is not counted, nor is the other requests' work that runs meanwhile; nested stages are charged
exclusively (an inner stage's time is taken out of the outer one's). After N decisions at saturation, each
stage's total over N is its cost per decision; ``transport`` is the process's whole CPU time (every
thread: uvicorn, grpc's poller, the event loop itself) less the named stages. The clocks' own cost is
measured in the server (a calibration loop) and reported, not hidden.

    python -m bench budget                      # writes bench/results/budget.{json,md}
    python -m bench.budget --baseline /work/main   # also another tree's server, side by side in one run
    python -m bench.budget serve --counters F ...  # (internal) the instrumented server process
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import importlib
import inspect
import json
import os
import signal
import statistics
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable, Generator
from pathlib import Path
from typing import Any

from bench.common import baseline_tree, commit_of, machine, write

STAGES = (
    "transport",
    "auth",
    "request validation",
    "tracking",
    "grounding",
    "inference",
    "violation check",
    "revision",
    "store",
    "orchestration",
    "inspector record",
    "response encoding",
    "garbage collection",
)
"""The rows of the budget, in the order of a decision."""

TARGETS: tuple[tuple[str, str], ...] = (
    ("auth", "services.gateway.auth:ApiKeyAuth.tenant"),
    # REST on FastAPI's route: the body's JSON parse and the dependency solving (header + body validation).
    ("request validation", "starlette.requests:Request.json"),
    ("request validation", "fastapi.routing:solve_dependencies"),
    ("request validation", "services.gateway.schema:CheckRequest.as_input"),
    ("request validation", "services.gateway.rest_hot:parse_check"),
    ("request validation", "services.gateway.grpc_service:input_from_proto"),
    ("tracking", "services.logic.tracking:Tracker.associate"),
    ("grounding", "services.logic.engine:SafetyLogic._ground"),
    ("grounding", "services.logic.mln:CompiledMLN.current_z"),
    ("inference", "services.logic.mln:CompiledMLN.infer"),
    # What assess does besides grounding and inference: activation, allowed sets, the action's check (δ_t),
    # and the decision built from it.
    ("violation check", "services.logic.engine:SafetyLogic.assess"),
    ("violation check", "services.logic.core:conservative_decision"),
    ("revision", "services.gateway.core:GatewayCore._revise"),
    # The window: the step's and decision's encodings, the record, the window cache, the Redis round trips.
    ("store", "services.logic.core:LogicCore.update"),
    ("store", "services.logic.store.redis:RedisWindowStore.read"),
    ("store", "services.logic.store.redis:RedisWindowStore.append"),
    # A revised decision stored over the logic's (issue #15's transaction order; absent before it).
    ("store", "services.gateway.core:GatewayCore._commit"),
    ("store", "services.logic.store.redis:RedisWindowStore.replace"),
    ("orchestration", "services.gateway.core:GatewayCore.check"),
    ("orchestration", "services.gateway.core:GatewayCore._check"),
    ("inspector record", "services.gateway.inspector:Inspector.record"),
    ("inspector record", "services.gateway.inspector:Inspector._drain"),
    ("response encoding", "services.core.rest:model_response"),
    ("response encoding", "services.gateway.rest_hot:encode_check"),
    ("response encoding", "services.gateway.grpc_service:response_to_proto"),
)
"""Each stage's entry points, ``module:Class.function``; a stage may have several (one per transport, or
per code version: an entry point the server's code lacks is listed in the results as absent)."""

TRANSPORTS = ("rest", "grpc", "stream")
SATURATION_S = 4.0
ROUNDS = 3
"""Samples per transport and tree, interleaved (their counters pooled)."""


# --- the server side -----------------------------------------------------------------------------------------
class StageClock:
    """Exclusive CPU time per stage on the thread that runs the stages (the event loop's).

    A timed section's own bookkeeping (the clock reads, the stack) falls partly outside its measured span,
    into the enclosing stage's: ``section_ns`` (calibrated) is taken out of that stage per nested section,
    so the clocks' cost is reported on its own line instead of inflating the outer stages."""

    def __init__(self, section_ns: float = 0.0) -> None:
        self.total_ns = dict.fromkeys(STAGES, 0)
        self.calls = dict.fromkeys(STAGES, 0)
        self.section_ns = section_ns
        self._stack: list[list[Any]] = []  # [stage, started_ns, children_ns]
        self._now = time.thread_time_ns

    def enter(self, stage: str) -> None:
        self._stack.append([stage, self._now(), 0])

    def leave(self) -> None:
        stage, started, children = self._stack.pop()
        elapsed = self._now() - started
        self.total_ns[stage] += elapsed - children
        self.calls[stage] += 1
        if self._stack:
            self._stack[-1][2] += elapsed + self.section_ns

    def timed(self, stage: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` charged to ``stage``: a coroutine function stays one (``create_task`` needs a coroutine)."""
        clock = self
        if _is_coroutine_function(fn):

            async def timed_coroutine(*args: Any, **kwargs: Any) -> Any:
                return await _Resumptions(clock, stage, fn(*args, **kwargs))

            timed_coroutine.__wrapped__ = fn  # type: ignore[attr-defined]
            return timed_coroutine

        def timed_call(*args: Any, **kwargs: Any) -> Any:
            clock.enter(stage)
            try:
                return fn(*args, **kwargs)
            finally:
                clock.leave()

        timed_call.__wrapped__ = fn  # type: ignore[attr-defined]
        return timed_call

    def calibrate(self, rounds: int = 20_000) -> float:
        """The clock's own cost of one timed section (enter + leave around nothing), in ns."""
        probe = StageClock()
        started = time.thread_time_ns()
        for _ in range(rounds):
            probe.enter("auth")
            probe.leave()
        return (time.thread_time_ns() - started) / rounds


class _Resumptions:
    """Awaits a coroutine, charging each resumption of it to a stage (suspended time is not CPU)."""

    __slots__ = ("clock", "stage", "coro")

    def __init__(self, clock: StageClock, stage: str, coro: Awaitable[Any]) -> None:
        self.clock, self.stage, self.coro = clock, stage, coro

    def __await__(self) -> Generator[Any, Any, Any]:
        coro: Any = self.coro
        clock, stage = self.clock, self.stage
        value: Any = None
        error: BaseException | None = None
        while True:
            clock.enter(stage)
            try:
                yielded = coro.send(value) if error is None else coro.throw(error)
            except StopIteration as done:
                return done.value
            finally:
                clock.leave()
            try:
                value, error = (yield yielded), None
            except GeneratorExit:
                coro.close()
                raise
            except BaseException as exc:  # thrown in (a cancellation): pass it on to the coroutine
                value, error = None, exc


def _is_coroutine_function(fn: Any) -> bool:
    return inspect.iscoroutinefunction(fn)


def instrument(clock: StageClock, targets: tuple[tuple[str, str], ...] = TARGETS) -> list[str]:
    """Wrap every entry point this code has; returns those it lacks."""
    absent = []
    for stage, target in targets:
        module_name, _, path = target.partition(":")
        try:
            owner: Any = importlib.import_module(module_name)
        except ModuleNotFoundError:
            absent.append(target)
            continue
        *parents, name = path.split(".")
        for parent in parents:
            owner = getattr(owner, parent, None)
        fn = getattr(owner, name, None) if owner is not None else None
        if fn is None:
            absent.append(target)
            continue
        setattr(owner, name, clock.timed(stage, fn))
    return absent


def collect_garbage_under(clock: StageClock) -> None:
    """Charge the collector's passes to a stage of their own: a pass runs inside whichever stage allocated
    past the threshold, which it would otherwise inflate (a full pass over a warm server takes milliseconds)."""

    def phase(event: str, _: dict[str, int]) -> None:
        if event == "start":
            clock.enter("garbage collection")
        else:
            clock.leave()

    gc.callbacks.append(phase)


def serve_main(argv: list[str]) -> int:
    """The gateway benchmark's server with the stages timed; SIGUSR1 writes the counters to ``--counters``."""
    parser = argparse.ArgumentParser(prog="python -m bench.budget serve")
    parser.add_argument("--counters", type=Path, required=True)
    args, rest = parser.parse_known_args(argv)
    section_ns = StageClock().calibrate()
    clock = StageClock(section_ns)
    absent = instrument(clock)
    collect_garbage_under(clock)
    snapshots = 0

    def dump(*_: object) -> None:
        nonlocal snapshots
        snapshots += 1
        data = {
            "snapshot": snapshots,
            "process_cpu_ns": time.process_time_ns(),
            "stage_ns": dict(clock.total_ns),
            "stage_calls": dict(clock.calls),
            "section_cost_ns": section_ns,
            "gc_collections": [g["collections"] for g in gc.get_stats()],
            "gc_tracked_objects": len(gc.get_objects()) if snapshots == 1 else None,
            "absent": absent,
        }
        partial = args.counters.with_suffix(".tmp")
        partial.write_text(json.dumps(data))
        partial.replace(args.counters)

    signal.signal(signal.SIGUSR1, dump)
    from bench import gateway

    return gateway.serve_main(rest)


# --- the orchestration ---------------------------------------------------------------------------------------
def _snapshot(server: Any, counters: Path, number: int) -> dict[str, Any]:
    os.kill(server.proc.pid, signal.SIGUSR1)
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        try:
            data: dict[str, Any] = json.loads(counters.read_text())
            if data["snapshot"] >= number:
                return data
        except (OSError, ValueError):
            pass
        time.sleep(0.02)
    raise RuntimeError("the budget server wrote no counters")


Sample = tuple[dict[str, Any], dict[str, Any], dict[str, Any]]  # counters before, after, the driver's run


def _diff(before: dict[str, Any], after: dict[str, Any], key: str) -> dict[str, int]:
    return {s: after[key][s] - before[key][s] for s in STAGES}


def _budget(samples: list[Sample]) -> dict[str, Any]:
    """The samples pooled (their counters summed), so the rows add up to the total; each sample's total too."""
    decisions = sum(run["decisions"] for _, _, run in samples)
    per = max(decisions, 1)
    stage_ns = {s: sum(_diff(b, a, "stage_ns")[s] for b, a, _ in samples) for s in STAGES}
    calls = sum(sum(_diff(b, a, "stage_calls").values()) for b, a, _ in samples) / per
    cpu_ns = sum(a["process_cpu_ns"] - b["process_cpu_ns"] for b, a, _ in samples)
    stages = {s: ns / per / 1000.0 for s, ns in stage_ns.items()}
    total = cpu_ns / per / 1000.0
    clocks = calls * samples[-1][1]["section_cost_ns"] / 1000.0
    stages["transport"] = total - clocks - sum(v for s, v in stages.items() if s != "transport")
    passes = [sum(a["gc_collections"][g] - b["gc_collections"][g] for b, a, _ in samples) for g in range(3)]
    return {
        "decisions": decisions,
        "total_us": round(total, 1),
        "stages_us": {s: round(v, 1) for s, v in stages.items()},
        "timed_sections_per_decision": round(calls, 1),
        "clock_cost_us": round(clocks, 1),
        "gc_passes_per_1000_decisions": [round(1000.0 * n / per, 2) for n in passes],
        "per_round_total_us": [
            round((a["process_cpu_ns"] - b["process_cpu_ns"]) / max(run["decisions"], 1) / 1000.0, 1)
            for b, a, run in samples
        ],
        "decisions_per_s": round(statistics.median(run["achieved_rps"] for _, _, run in samples), 1),
        "errors": sum(run["errors"] for _, _, run in samples),
    }


class _BudgetServer:
    """One instrumented server (``root``'s code) and its counters."""

    def __init__(self, root: Path, name: str, *, redis_url: str, prefix: str) -> None:
        from bench.gateway import _cpus, _Server

        server_cpus, self.driver_cpus = _cpus()
        work = Path(tempfile.mkdtemp(prefix=f"guardad-budget-{name}-"))
        self.counters, self.name, self.root = work / "counters.json", name, root
        self.server = _Server(
            *("--counters", str(self.counters), "--redis-url", redis_url, "--prefix", prefix),
            cpus=server_cpus,
            log=work / "server.log",
            module="bench.budget",
            root=root,
        )
        self.number = 0
        self.absent: list[str] = []

    def run(self, transport: str, seconds: float, tag: str) -> dict[str, Any]:
        from bench.gateway import _run_driver

        tag = f"{tag}{self.name[:4]}{transport}{int(time.time() * 1000) % 1000000}"
        return _run_driver(self.server, self.driver_cpus, transport=transport, duration_s=seconds, tag=tag)

    def sample(self, transport: str, seconds: float) -> Sample:
        self.number += 1
        before = _snapshot(self.server, self.counters, self.number)
        run = self.run(transport, seconds, "s")
        time.sleep(0.3)  # the inspector's background writes of the last decisions
        self.number += 1
        after = _snapshot(self.server, self.counters, self.number)
        self.absent = after["absent"]
        return before, after, run


def measure_trees(
    trees: dict[str, Path], *, seconds: float, rounds: int, redis_url: str, prefix: str
) -> dict[str, Any]:
    """Every tree's server on every transport, interleaved: round after round, each transport on each server
    in turn (the order flips every round), so the machine's drift falls on all of them alike."""
    servers: list[_BudgetServer] = []
    try:
        for name, root in trees.items():
            servers.append(_BudgetServer(root, name, redis_url=redis_url, prefix=prefix))
        samples: dict[str, dict[str, list[Sample]]] = {s.name: {t: [] for t in TRANSPORTS} for s in servers}
        for t in TRANSPORTS:
            for server in servers:
                server.run(t, 0.5, "w")  # warm-up
        for i in range(rounds):
            for t in TRANSPORTS:
                for server in servers if i % 2 == 0 else servers[::-1]:
                    samples[server.name][t].append(server.sample(t, seconds))
    finally:
        for server in servers:
            server.server.stop()
    return {
        s.name: {"root": str(s.root), "absent_entry_points": s.absent}
        | {t: _budget(samples[s.name][t]) for t in TRANSPORTS}
        for s in servers
    }


def measure(*, baseline: Path | None = None, quick: bool = False, rounds: int = ROUNDS) -> dict[str, Any]:
    from tests.redis_server import delete_prefixed, ensure_redis_url, unique_prefix

    seconds = SATURATION_S * (0.25 if quick else 1.0)
    url = ensure_redis_url()
    prefix = unique_prefix()
    results: dict[str, Any] = {
        "machine": machine(),
        "load_average_at_start": os.getloadavg(),
        "workload": "bench.gateway: 8 entities per step, every 10th a red-light violation, 32 in flight, "
        "Redis windows + inspector history, auth on, server pinned to one core",
        "seconds_per_transport": seconds,
        "rounds": rounds,
        "trees": {},
    }
    try:
        trees = {"this": Path(__file__).resolve().parents[1]}
        if baseline is not None:
            trees = {
                "baseline": baseline_tree(baseline, Path(tempfile.mkdtemp(prefix="guardad-base-")))
            } | trees
        results["trees"] = measure_trees(trees, seconds=seconds, rounds=rounds, redis_url=url, prefix=prefix)
    finally:
        asyncio.run(delete_prefixed(url, prefix))
    if baseline is not None:
        results["baseline_source"] = str(baseline)
        results["baseline_commit"] = commit_of(baseline)
    results["load_average_at_end"] = os.getloadavg()
    return results


def _markdown(r: dict[str, Any]) -> str:
    m = r["machine"]
    names = list(r["trees"])
    head = "| stage | " + " | ".join(
        f"{label} ({n})" if len(names) > 1 else label
        for n in names
        for label in ("REST", "gRPC unary", "gRPC stream")
    )
    cols = [(n, t) for n in names for t in TRANSPORTS]
    lines = [head + " |", "|---" * (len(cols) + 1) + "|"]
    for stage in STAGES:
        lines.append(
            f"| {stage} | "
            + " | ".join(f"{r['trees'][n][t]['stages_us'][stage]:.1f}" for n, t in cols)
            + " |"
        )

    def row(label: str, cell: Callable[[dict[str, Any]], str]) -> None:
        lines.append(f"| {label} | " + " | ".join(cell(r["trees"][n][t]) for n, t in cols) + " |")

    row("the clocks (this measurement's own cost)", lambda x: f"{x['clock_cost_us']:.1f}")
    row("**total CPU per decision**", lambda x: f"**{x['total_us']:.1f}**")
    row("decisions/s (instrumented)", lambda x: f"{x['decisions_per_s']:.0f}")
    row(
        "collector passes per 1,000 decisions (gen 0 / 1 / 2)",
        lambda x: " / ".join(f"{v:g}" for v in x["gc_passes_per_1000_decisions"]),
    )
    ratio = ""
    if "baseline" in r["trees"]:
        b, t_ = r["trees"]["baseline"], r["trees"]["this"]
        ratio = "\n\nCPU per decision, this tree / baseline: " + ", ".join(
            f"{label} {t_[t]['total_us'] / b[t]['total_us']:.2f}"
            for t, label in zip(TRANSPORTS, ("REST", "gRPC unary", "gRPC stream"), strict=True)
        )
        ratio += f" (baseline: {r.get('baseline_source')}, commit {str(r.get('baseline_commit'))[:12]})."

        def paired(t: str) -> str:
            pairs = zip(t_[t].get("per_round_total_us", []), b[t].get("per_round_total_us", []), strict=True)
            return ", ".join(f"{x / y:.2f}" for x, y in pairs)

        ratio += " Round by round (each pair measured back to back): " + "; ".join(
            f"{label} {paired(t)}"
            for t, label in zip(TRANSPORTS, ("REST", "gRPC unary", "gRPC stream"), strict=True)
        )
        ratio += "."
    absent = {n: r["trees"][n].get("absent_entry_points", []) for n in names}
    start, end = r["load_average_at_start"], r["load_average_at_end"]
    return (
        "# CPU budget of one decision\n\n"
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}. Load average (1, 5, 15 min) "
        f"{', '.join(f'{x:.2f}' for x in start)} at the start, {', '.join(f'{x:.2f}' for x in end)} at the end. "
        f"Workload: {r['workload']}; {r.get('rounds', 1)} rounds of {r['seconds_per_transport']} s at saturation "
        "per transport and tree, interleaved, their counters pooled.\n\n"
        "Microseconds of server CPU per decision, by stage (each stage's entry points timed with a CPU clock "
        "per resumption, nested stages charged exclusively; `transport` is the process's whole CPU time — "
        "HTTP/gRPC, the event loop, every thread — less the named stages and the clocks' own cost, calibrated in "
        "the server and shown on its own line; the rows add up to the total).\n\n"
        + "\n".join(lines)
        + ratio
        + "\n\nEntry points absent from the code "
        "measured (its stage is then inside another): "
        + "; ".join(f"{n}: {', '.join(a) or 'none'}" for n, a in absent.items())
        + "\n"
    )


def run(
    out_dir: Path, *, quick: bool = False, baseline: Path | None = None, rounds: int = ROUNDS
) -> dict[str, Any]:
    results = measure(baseline=baseline, quick=quick, rounds=rounds)
    write(out_dir, "budget", results, _markdown(results))
    return results


def main(argv: list[str]) -> int:
    if argv and argv[0] == "serve":
        return serve_main(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m bench.budget")
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--quick", action="store_true", help="a quarter of the durations (a smoke run)")
    parser.add_argument("--baseline", type=Path, help="another source tree (e.g. a worktree of main)")
    parser.add_argument(
        "--rounds", type=int, default=ROUNDS, help="interleaved samples per transport and tree"
    )
    args = parser.parse_args(argv)
    print(_markdown(run(args.out, quick=args.quick, baseline=args.baseline, rounds=args.rounds)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
