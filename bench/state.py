"""Logic-state benchmark: steps through LogicCore with the Redis store vs the memory store, n=4.

Per step: tracking + logic + the window (from the process's window cache, or read from the store) + one atomic
append. Measured in one run for 1 session (sequential) and 100 concurrent sessions, with the window cache on
(the default) and off (a store read every step); "Redis adds" is the difference against the memory store.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

import orjson

from bench.common import machine, summary_us, write
from bench.logic import make_steps
from services.core.domain import Step
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.settings import LogicSettings
from services.logic.store import MemoryWindowStore, RedisWindowStore, WindowStore
from tests.redis_server import delete_prefixed, ensure_redis_url, unique_prefix

ENTITIES = 10


def _session_steps(session: str, count: int) -> list[Step]:
    raw = make_steps(count, ENTITIES, seed=hash(session) % 1000)
    return [Step.model_validate_json(orjson.dumps({**s, "session_id": session})) for s in raw]


async def _drive(core: LogicCore, sessions: int, steps_each: int, name: str) -> tuple[list[int], float]:
    per_session = {f"{name}-{i}": _session_steps(f"{name}-{i}", steps_each) for i in range(sessions)}
    samples: list[int] = []

    async def one(steps: list[Step]) -> None:
        for step in steps:
            t0 = time.perf_counter_ns()
            await core.update("bench", step)
            samples.append(time.perf_counter_ns() - t0)

    started = time.perf_counter()
    await asyncio.gather(*(one(s) for s in per_session.values()))
    return samples, time.perf_counter() - started


async def _measure(
    store: WindowStore, sessions: int, steps_each: int, *, cache: bool = True
) -> dict[str, Any]:
    settings = LogicSettings(order=4) if cache else LogicSettings(order=4, window_cache_sessions=0)
    core = LogicCore(SafetyLogic.from_settings(settings), store)
    await _drive(core, min(sessions, 10), 20, "warmup")
    samples, elapsed = await _drive(core, sessions, steps_each, "bench")
    out = summary_us(samples)
    out["steps_per_s"] = round(len(samples) / elapsed, 1)
    out["degraded_steps"] = int(core.metrics.degraded._value.get())  # type: ignore[attr-defined]
    # Under 100 concurrent sessions the latency of a step is mostly queueing; the busy time per step is not.
    out["busy_us_per_step"] = round(elapsed / len(samples) * 1e6, 1)
    return out


async def _run() -> dict[str, Any]:
    url = ensure_redis_url()
    prefix = unique_prefix()
    results: dict[str, Any] = {"machine": machine(), "entities_per_step": ENTITIES, "order": 4}
    try:
        for label, sessions, steps_each in (("1_session", 1, 2000), ("100_sessions", 100, 30)):
            memory = await _measure(MemoryWindowStore(), sessions, steps_each)
            redis_store = RedisWindowStore.from_url(url, prefix=prefix, timeout_s=1.0, max_connections=256)
            try:
                redis = await _measure(redis_store, sessions, steps_each)
                await delete_prefixed(url, prefix)
                uncached = await _measure(redis_store, sessions, steps_each, cache=False)
            finally:
                await redis_store.close()
            results[label] = {
                "memory": memory,
                "redis": redis,
                "redis_no_cache": uncached,
                "redis_adds_median_us": round(redis["median_us"] - memory["median_us"], 2),
                "redis_adds_busy_us": round(redis["busy_us_per_step"] - memory["busy_us_per_step"], 1),
                "redis_no_cache_adds_busy_us": round(
                    uncached["busy_us_per_step"] - memory["busy_us_per_step"], 1
                ),
            }
            await delete_prefixed(url, prefix)
    finally:
        await delete_prefixed(url, prefix)
    return results


def run(out_dir: Path) -> dict[str, Any]:
    results = asyncio.run(_run())
    m = results["machine"]
    rows = []
    for label in ("1_session", "100_sessions"):
        for kind in ("memory", "redis", "redis_no_cache"):
            r = results[label][kind]
            name = {"redis_no_cache": "redis, window cache off"}.get(kind, kind)
            rows.append(
                f"| {label.replace('_', ' ')} | {name} | {r['steps_per_s']} | {r['busy_us_per_step']} | "
                f"{r['median_us']} | {r['p99_us']} | {r['degraded_steps']} |"
            )
    adds = [results["1_session"]["redis_adds_median_us"], results["100_sessions"]["redis_adds_busy_us"]]
    uncached = results["100_sessions"]["redis_no_cache_adds_busy_us"]
    md = (
        "# Logic-state benchmark\n\n"
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; Redis on loopback; n=4, "
        f"{ENTITIES} entities per step; per step: the window (cached, or a store read) + tracking + logic + "
        "atomic append; the store is reached through the pipelined client (a plain redis:// URL).\n\n"
        "| sessions | store | steps/s | busy µs/step | median µs | p99 µs | degraded |\n|---|---|---|---|---|---|---|\n"
        + "\n".join(rows)
        + f"\n\nRedis adds {adds[0]} µs to the median step of one session and {adds[1]} µs of busy time per "
        f"step with 100 concurrent sessions ({uncached} µs with the window cache off, a read every step; "
        "target ≤ 1000 µs). With 100 sessions in flight a step's latency is "
        "mostly queueing behind the others on one event loop, so busy time per step is the comparable figure.\n"
    )
    write(out_dir, "state", results, md)
    return results
