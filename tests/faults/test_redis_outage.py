"""Redis killed and restarted under load (a private redis-server): every step is answered (no 5xx), answers
during the outage are marked degraded, and the guard uses Redis again within a second of its return."""

from __future__ import annotations

import asyncio
import time

from services.logic.settings import LogicSettings
from tests.faults.conftest import gateway, metric, step
from tests.redis_server import RedisServer, ping

RATE = 100.0  # steps/s over all sessions
SESSIONS = 5


async def test_redis_killed_and_restarted_under_load() -> None:
    with RedisServer() as redis:
        logic = LogicSettings(store="redis", redis_url=redis.url, redis_timeout_s=0.05)
        async with gateway(logic=logic) as (client, _core):
            answers: list[tuple[float, int, bool]] = []  # (sent at, status, degraded)
            stop = asyncio.Event()

            async def vehicle(name: str, offset: float) -> None:
                seq = 0
                next_at = time.monotonic() + offset
                while not stop.is_set() and seq < 2000:
                    await asyncio.sleep(max(0.0, next_at - time.monotonic()))
                    next_at += SESSIONS / RATE
                    seq += 1
                    sent = time.monotonic()
                    r = await client.post("/v1/guard/check", json=step(name, seq, red=seq % 7 == 0))
                    answers.append((sent, r.status_code, r.status_code == 200 and r.json()["degraded"]))

            load = [asyncio.create_task(vehicle(f"v{i}", i / RATE)) for i in range(SESSIONS)]
            try:
                await asyncio.sleep(0.8)
                killed_at = time.monotonic()
                redis.kill()
                await asyncio.sleep(1.0)
                restart_at = time.monotonic()
                redis.start()
                assert ping(redis.port)
                back_at = time.monotonic()
                await asyncio.sleep(1.5)
            finally:
                stop.set()
                await asyncio.wait_for(asyncio.gather(*load), 10.0)
            metrics = (await client.get("/metrics")).text

    statuses = {s for _, s, _ in answers}
    assert statuses == {200}, f"statuses seen: {statuses}"  # no 5xx (nor anything else)
    before = [d for t, _, d in answers if t < killed_at]
    # Steps sent while Redis was down (not those still in flight when it restarts: they may be served by it).
    during = [d for t, _, d in answers if killed_at + 0.05 < t < restart_at - 0.05]
    after = [(t, d) for t, _, d in answers if t >= back_at]
    assert before and not any(before)
    assert len(during) >= 40 and all(during), "answers during the outage are marked degraded"
    recovered = next(t for t, d in after if not d)
    assert recovered - back_at < 1.0, f"recovered {recovered - back_at:.2f} s after Redis returned"
    assert not any(d for t, d in after if t > recovered + 0.2), "no relapse once recovered"
    assert metric(metrics, "guardad_degraded_total") >= len(during)
