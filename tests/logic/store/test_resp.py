"""The pipelined Redis client of the window store: URLs, replies matched to callers under concurrency, error
replies, authentication and database selection, and failures (refused, silent server) against real servers."""

from __future__ import annotations

import asyncio
import time

import pytest

from services.core.errors import NotReady
from services.logic.store import RedisWindowStore, SessionKey
from services.logic.store.resp import PipelinedRedis, RespError, RespUnavailable
from tests.redis_server import RedisServer, ensure_redis_url, free_port, unique_prefix


def test_only_plain_redis_urls_are_taken() -> None:
    c = PipelinedRedis.from_url("redis://:s%40cret@db.example:6380/3", timeout_s=0.1)
    assert c is not None and (c.host, c.port, c.db, c._auth) == ("db.example", 6380, 3, (None, "s@cret"))
    c = PipelinedRedis.from_url("redis://app:pw@localhost", timeout_s=0.1)
    assert c is not None and (c.port, c.db, c._auth) == (6379, 0, ("app", "pw"))
    for other in (
        "rediss://localhost:6379/0",  # TLS
        "unix:///tmp/redis.sock",
        "redis://localhost:6379/0?socket_timeout=1",
        "redis://localhost:6379/zero",
    ):
        assert PipelinedRedis.from_url(other, timeout_s=0.1) is None, other


async def test_concurrent_commands_get_their_own_replies() -> None:
    client = PipelinedRedis.from_url(ensure_redis_url(), timeout_s=2.0)
    assert client is not None
    prefix = unique_prefix()
    keys = [f"{prefix}k{i}" for i in range(300)]
    try:
        await asyncio.gather(*(client.execute("SET", k, f"value-{i}", "EX", 60) for i, k in enumerate(keys)))
        values = await asyncio.gather(*(client.execute("GET", k) for k in reversed(keys)))
        assert values == [f"value-{i}".encode() for i in reversed(range(300))]
        # An error reply is that caller's error only; the connection goes on serving.
        with pytest.raises(RespError) as caught:
            await client.execute("INCR", keys[0])  # not an integer
        assert caught.value.code == "ERR"
        assert await client.execute("GET", keys[1]) == b"value-1"
    finally:
        await client.execute("DEL", *keys)
        await client.close()


async def test_password_and_database_are_applied(private_redis: RedisServer) -> None:
    admin = PipelinedRedis.from_url(private_redis.url, timeout_s=2.0)
    assert admin is not None
    await admin.execute("CONFIG", "SET", "requirepass", "s3cret")
    await admin.close()
    refused = PipelinedRedis.from_url(private_redis.url, timeout_s=2.0)
    assert refused is not None
    with pytest.raises(RespError) as caught:
        await refused.execute("GET", "x")
    assert caught.value.code == "NOAUTH"
    await refused.close()
    # The window store over it reports an outage (decide degraded, readiness false), never a crash.
    store = RedisWindowStore.from_url(private_redis.url, timeout_s=2.0)
    with pytest.raises(NotReady, match="NOAUTH"):
        await store.read(SessionKey("t", "s"))
    assert not await store.ping()
    await store.close()
    wrong = PipelinedRedis.from_url(f"redis://:nope@127.0.0.1:{private_redis.port}/0", timeout_s=2.0)
    assert wrong is not None
    with pytest.raises(RespUnavailable, match="cannot connect"):
        await wrong.execute("PING")
    client = PipelinedRedis.from_url(f"redis://:s3cret@127.0.0.1:{private_redis.port}/2", timeout_s=2.0)
    assert client is not None
    await client.execute("SET", "where", "db2")
    assert await client.execute("GET", "where") == b"db2"
    db0 = PipelinedRedis.from_url(f"redis://:s3cret@127.0.0.1:{private_redis.port}/0", timeout_s=2.0)
    assert db0 is not None and await db0.execute("GET", "where") is None
    await client.close()
    await db0.close()


async def test_refused_and_silent_servers_fail_within_the_bound(private_redis: RedisServer) -> None:
    nothing = PipelinedRedis("127.0.0.1", free_port(), timeout_s=0.2)
    with pytest.raises(RespUnavailable):
        await nothing.execute("PING")
    client = PipelinedRedis.from_url(private_redis.url, timeout_s=0.2)
    assert client is not None
    assert await client.execute("PING") == b"PONG"
    private_redis.pause()
    try:
        started = time.monotonic()
        results = await asyncio.gather(*(client.execute("PING") for _ in range(5)), return_exceptions=True)
        assert all(isinstance(r, RespUnavailable) for r in results)
        assert time.monotonic() - started < 1.0
    finally:
        private_redis.resume()
    assert await client.execute("PING") == b"PONG"  # a new connection once the server answers again
    private_redis.kill()
    with pytest.raises(RespUnavailable):
        await client.execute("PING")
    private_redis.start()
    assert await client.execute("PING") == b"PONG"
    await client.close()
    with pytest.raises(RespUnavailable, match="closed"):
        await client.execute("PING")
