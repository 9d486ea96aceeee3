"""What is specific to :class:`RedisWindowStore`: key layout, expiry in Redis, script reload, faults, and
agreement with the memory store. Tests that kill, pause or flush Redis use a private server."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from redis.asyncio import Redis
from redis.crc import key_slot

from services.core.errors import InvalidInput, NotReady
from services.logic.store import (
    AppendStatus,
    MemoryWindowStore,
    RedisWindowStore,
    SessionKey,
    StoredStep,
)
from tests.redis_server import RedisServer, delete_prefixed, free_port

TTL_S = 30.0
TEST_TIMEOUT_S = 2.0  # behaviour tests: generous, so a loaded machine does not flake
FAULT_TIMEOUT_S = 0.2
# A failure must surface within this bound, not hang (the store's timeout is FAULT_TIMEOUT_S).
FAULT_BOUND_S = 2.0


def step(seq: int, digest: str | None = None) -> StoredStep:
    return StoredStep(
        seq=seq, digest=digest or f"d{seq}", record=f"r{seq}".encode(), decision=f"a{seq}".encode()
    )


async def keys_under(url: str, prefix: str) -> list[str]:
    client = Redis.from_url(url, decode_responses=True)
    try:
        return sorted([key async for key in client.scan_iter(match=f"{prefix}*")])
    finally:
        await client.aclose()


async def elapsed(awaitable: Awaitable[object]) -> tuple[BaseException | None, float]:
    """Run ``awaitable``; return what it raised (or None) and how long it took."""
    start = time.monotonic()
    try:
        await awaitable
    except Exception as exc:
        return exc, time.monotonic() - start
    return None, time.monotonic() - start


# --- key layout ---------------------------------------------------------------------------------------------


async def test_keys_use_the_cluster_hash_tag(
    redis_store: RedisWindowStore, redis_url: str, redis_prefix: str
) -> None:
    sessions = [SessionKey("acme", "veh-42"), SessionKey("acme", "veh:7 {b}"), SessionKey("x%y", "s")]
    for key in sessions:
        await redis_store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
    names = await keys_under(redis_url, redis_prefix)
    assert names == sorted(
        [
            f"{redis_prefix}{{acme:veh-42}}:window",
            f"{redis_prefix}{{acme:veh%3A7 %7Bb%7D}}:window",
            f"{redis_prefix}{{x%25y:s}}:window",
        ]
    )
    for name, key in zip(names, sorted(sessions, key=redis_store.redis_key), strict=True):
        assert name == redis_store.redis_key(key)
        # Cluster hashes only what is inside the first {...}: the tag, whatever the prefix and suffix.
        assert key_slot(name.encode()) == key_slot(key.hash_tag.strip("{}").encode())


async def test_the_window_key_carries_the_ttl(redis_store: RedisWindowStore, redis_url: str) -> None:
    key = SessionKey("t", "s")
    await redis_store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=5.0)
    client = Redis.from_url(redis_url)
    try:
        pttl = await client.pttl(redis_store.redis_key(key))
        await redis_store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=9.5)
        refreshed = await client.pttl(redis_store.redis_key(key))
    finally:
        await client.aclose()
    assert 4000 < pttl <= 5000
    assert 9000 < refreshed <= 9500


async def test_reset_deletes_every_key_of_the_session(
    redis_store: RedisWindowStore, redis_url: str, redis_prefix: str
) -> None:
    key = SessionKey("t", "s")
    await redis_store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
    assert await keys_under(redis_url, redis_prefix) != []
    assert await redis_store.reset(key) is True
    assert await keys_under(redis_url, redis_prefix) == []


def test_a_prefix_with_braces_is_rejected() -> None:
    client = Redis()  # never connects
    for prefix in ("guard{ad}:", "{", "}"):
        with pytest.raises(InvalidInput):
            RedisWindowStore(client, prefix=prefix, owns_client=False)


# --- server state and faults (private servers) --------------------------------------------------------------


async def test_script_is_reloaded_after_script_flush(private_redis: RedisServer) -> None:
    async with RedisWindowStore.from_url(private_redis.url, timeout_s=TEST_TIMEOUT_S) as store:
        await store.append(SessionKey("t", "s"), step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
        client = Redis.from_url(private_redis.url)
        try:
            await client.script_flush()  # as after a restart or failover to a replica without the script
        finally:
            await client.aclose()
        result = await store.append(
            SessionKey("t", "s"), step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S
        )
        assert result.status is AppendStatus.APPENDED


async def test_killed_redis_raises_not_ready_quickly_then_recovers(private_redis: RedisServer) -> None:
    key = SessionKey("t", "s")
    async with RedisWindowStore.from_url(private_redis.url, timeout_s=FAULT_TIMEOUT_S) as store:
        # Concurrent reads first: they share the one pipelined connection, which the kill below breaks.
        await asyncio.gather(*(store.read(key) for _ in range(8)))
        await store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)

        private_redis.kill()
        for op in (
            store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S),
            store.read(key),
            store.reset(key),
        ):
            exc, took = await elapsed(op)
            assert isinstance(exc, NotReady), exc
            assert "redis window store unavailable" in exc.message
            assert took < FAULT_BOUND_S
        assert await store.ping() is False

        private_redis.start()  # same port, empty (no persistence)
        assert await store.ping() is True
        result = await store.append(key, step(2), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
        assert result.status is AppendStatus.APPENDED
        assert await asyncio.gather(*(store.read(key) for _ in range(8))) == [[step(2)]] * 8


async def test_hung_redis_times_out_then_an_identical_retry_is_idempotent(private_redis: RedisServer) -> None:
    key = SessionKey("t", "s")
    async with RedisWindowStore.from_url(private_redis.url, timeout_s=FAULT_TIMEOUT_S) as store:
        await store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)

        private_redis.pause()
        try:
            exc, took = await elapsed(store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S))
            assert isinstance(exc, NotReady), exc
            assert FAULT_TIMEOUT_S * 0.5 < took < FAULT_BOUND_S
            exc, took = await elapsed(store.read(key))
            assert isinstance(exc, NotReady) and took < FAULT_BOUND_S
            start = time.monotonic()
            assert await store.ping() is False
            assert time.monotonic() - start < FAULT_BOUND_S
        finally:
            private_redis.resume()

        # The timed-out append may still have run once Redis woke up; retrying it is safe either way.
        result = await store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S)
        assert result.status in {AppendStatus.APPENDED, AppendStatus.DUPLICATE}
        assert await store.read(key) == [step(1), step(2)]


async def test_unreachable_redis_at_start_is_not_ready() -> None:
    store = RedisWindowStore.from_url(f"redis://127.0.0.1:{free_port()}/0", timeout_s=FAULT_TIMEOUT_S)
    try:
        exc, took = await elapsed(store.read(SessionKey("t", "s")))
        assert isinstance(exc, NotReady) and took < FAULT_BOUND_S
        assert await store.ping() is False
    finally:
        await store.close()


# --- agreement with the memory store ------------------------------------------------------------------------

SESSIONS = [SessionKey("t", "a"), SessionKey("t", "b"), SessionKey("u", "a")]

_append_op = st.tuples(
    st.just("append"),
    st.integers(0, len(SESSIONS) - 1),
    st.integers(0, 12),  # seq: small, so duplicates, conflicts and stale seqs are common
    st.sampled_from(["x", "y"]),  # digest variant
    st.one_of(st.just("last"), st.none(), st.integers(0, 12)),  # expected_last_seq; "last": the right one
    st.integers(1, 4),  # max_len
)
_other_op = st.tuples(st.sampled_from(["read", "reset"]), st.integers(0, len(SESSIONS) - 1))
_ops = st.lists(st.one_of(_append_op, _append_op, _append_op, _other_op), max_size=30)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ops=_ops)
def test_redis_agrees_with_memory_on_random_histories(
    redis_url: str, redis_prefix: str, ops: list[tuple[Any, ...]]
) -> None:
    asyncio.run(_compare(redis_url, redis_prefix, ops))


async def _compare(url: str, prefix: str, ops: list[tuple[Any, ...]]) -> None:
    memory = MemoryWindowStore()
    redis = RedisWindowStore.from_url(url, prefix=prefix, timeout_s=TEST_TIMEOUT_S)
    try:
        for key in SESSIONS:
            await redis.reset(key)  # the prefix is per test, shared by its examples
        for op in ops:
            key = SESSIONS[op[1]]
            if op[0] == "append":
                _, _, seq, digest, expected, max_len = op
                if expected == "last":
                    window = await memory.read(key)
                    expected = window[-1].seq if window else None
                s = StoredStep(
                    seq=seq, digest=digest, record=f"{seq}{digest}".encode(), decision=digest.encode()
                )
                got = await redis.append(key, s, expected_last_seq=expected, max_len=max_len, ttl_s=TTL_S)
                want = await memory.append(key, s, expected_last_seq=expected, max_len=max_len, ttl_s=TTL_S)
                assert got == want
            elif op[0] == "reset":
                assert await redis.reset(key) == await memory.reset(key)
            else:
                assert await redis.read(key) == await memory.read(key)
        for key in SESSIONS:
            assert await redis.read(key) == await memory.read(key)
    finally:
        await redis.close()
        await delete_prefixed(url, prefix)
