"""Redis killed and restarted under load (a private redis-server): every step is answered (no 5xx), answers
during the outage are marked degraded, and the guard uses Redis again within a second of its return."""

from __future__ import annotations

import asyncio
import time

import grpc.aio
from grpc_health.v1 import health_pb2, health_pb2_grpc

from services.gateway.grpc_service import SERVICE_NAME, create_grpc_server
from services.logic.settings import LogicSettings
from tests.faults.conftest import gateway, metric, step
from tests.redis_server import RedisServer, ping

RATE = 100.0  # steps/s over all sessions
SESSIONS = 5


async def test_redis_killed_and_restarted_under_load() -> None:
    with RedisServer() as redis:
        # The default timeout: a killed Redis refuses connections at once, so the outage shows without a short
        # timeout, and a short one makes a loaded machine's slow replies after the restart look like a relapse.
        logic = LogicSettings(store="redis", redis_url=redis.url, redis_timeout_s=0.2)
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


async def test_the_gateway_stays_ready_while_redis_is_down() -> None:
    """Readiness is whether the process can answer, and without Redis it can (degraded): REST readiness and
    gRPC health stay up through the outage, while /health/deps and guardad_dependency_up report Redis down."""
    with RedisServer() as redis:
        # The default timeout: a killed Redis refuses connections at once, so the outage shows without a short
        # timeout, and a short one makes a loaded machine's slow replies after the restart look like a relapse.
        logic = LogicSettings(store="redis", redis_url=redis.url, redis_timeout_s=0.2)
        async with gateway(logic=logic) as (client, core):
            server, port = create_grpc_server(core, "127.0.0.1:0")
            await server.start()
            channel = grpc.aio.insecure_channel(f"127.0.0.1:{port}")
            health = health_pb2_grpc.HealthStub(channel)
            try:

                async def observe(seq: int) -> tuple[int, bool, int, bool, dict[str, bool], float]:
                    answer = await client.post("/v1/guard/check", json=step("car", seq, red=seq % 3 == 0))
                    ready = await client.get("/health/ready")
                    serving = await health.Check(health_pb2.HealthCheckRequest(service=SERVICE_NAME))
                    deps = (await client.get("/health/deps")).json()["dependencies"]
                    up = metric(
                        (await client.get("/metrics")).text, "guardad_dependency_up", dependency="redis"
                    )
                    return (
                        answer.status_code,
                        answer.status_code == 200 and answer.json()["degraded"],
                        ready.status_code,
                        serving.status == health_pb2.HealthCheckResponse.SERVING,
                        deps,
                        up,
                    )

                before = await observe(1)
                redis.kill()
                during = [await observe(seq) for seq in range(2, 12)]
                redis.start()
                assert ping(redis.port)
                after = await observe(12)
            finally:
                await channel.close()
                await server.stop(0)

    assert before == (200, False, 200, True, {"redis": True}, 1.0)
    for status, degraded, ready, serving, deps, up in during:
        assert (status, degraded) == (200, True), "answered, marked degraded"
        assert (ready, serving) == (200, True), "still ready over REST and gRPC"
        assert (deps, up) == ({"redis": False}, 0.0), "the dependency is reported down"
    assert after == (200, False, 200, True, {"redis": True}, 1.0)
