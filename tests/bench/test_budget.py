"""The CPU budget's clocks (bench/budget.py): a stage is charged its own CPU time, not the time it spends
suspended, nor its nested stages', nor the other tasks' that run while it waits."""

from __future__ import annotations

import asyncio
import time

from bench.budget import StageClock


def _burn(ms: float) -> None:
    """Spend ``ms`` of this thread's CPU time."""
    end = time.thread_time_ns() + int(ms * 1e6)
    while time.thread_time_ns() < end:
        pass


async def test_a_coroutine_is_charged_its_resumptions_only() -> None:
    clock = StageClock()

    async def inner() -> str:
        _burn(4)
        await asyncio.sleep(0.05)  # suspended: no CPU
        _burn(4)
        return "inner"

    async def outer() -> str:
        _burn(6)
        result: str = await timed_inner()
        await asyncio.sleep(0.02)
        _burn(6)
        return result

    async def bystander() -> None:  # runs while the stages wait; charged to neither
        await asyncio.sleep(0.01)
        _burn(20)

    timed_inner = clock.timed("store", inner)
    timed_outer = clock.timed("orchestration", outer)
    assert asyncio.iscoroutinefunction(timed_outer)  # create_task takes what it returns
    result, _ = await asyncio.gather(timed_outer(), bystander())
    assert result == "inner"
    store_ms, outer_ms = clock.total_ns["store"] / 1e6, clock.total_ns["orchestration"] / 1e6
    assert 8 <= store_ms < 11, store_ms
    assert 12 <= outer_ms < 15, outer_ms  # its own 12 ms: not the inner's 8, not the bystander's 20
    assert clock.calls["store"] == 2 and clock.calls["orchestration"] == 3  # one per resumption


def test_a_function_is_charged_without_its_nested_stages_and_errors_still_count() -> None:
    clock = StageClock()

    def parse() -> None:
        _burn(3)
        raise ValueError("bad")

    timed_parse = clock.timed("request validation", parse)

    def handle() -> None:
        _burn(5)
        try:
            timed_parse()
        except ValueError:
            pass

    clock.timed("auth", handle)()
    assert 3 <= clock.total_ns["request validation"] / 1e6 < 5
    assert 5 <= clock.total_ns["auth"] / 1e6 < 7
    assert clock.calibrate(1000) > 0
