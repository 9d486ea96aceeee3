"""WAIT after each window write (GUARDAD_LOGIC_REDIS_WAIT_REPLICAS): a write the replicas do not acknowledge
in time is NotReady (the step is then answered degraded) though it stays on the master, reads and replays
wait for nothing, and the settings reach the store. The contract tests run with WAIT too (conftest.py)."""

from __future__ import annotations

import time

import pytest
from pydantic import ValidationError

from services.core.errors import NotReady
from services.logic.core import make_store
from services.logic.settings import LogicSettings
from services.logic.store import AppendStatus, RedisWindowStore, SessionKey, StoredStep
from services.logic.store.resp import PipelinedRedis
from tests.redis_server import RedisClusterServers, RedisSentinelServers, RedisServer, sync_client

TTL_S = 30.0
KEY = SessionKey("tenant", "car")


def step(seq: int) -> StoredStep:
    return StoredStep(seq=seq, digest=f"d{seq}", record=f"r{seq}".encode(), decision=f"a{seq}".encode())


async def test_more_replicas_than_a_cluster_slot_has_is_not_ready_but_kept(
    redis_cluster: RedisClusterServers, redis_prefix: str
) -> None:
    # Each master has one replica: WAIT 2 can never be met, so the write is refused as not durable, after the
    # WAIT's own timeout and not the call's.
    store = RedisWindowStore.from_topology(
        redis_cluster.topology, prefix=redis_prefix, timeout_s=2.0, wait_replicas=2, wait_timeout_s=0.05
    )
    try:
        started = time.monotonic()
        with pytest.raises(NotReady, match="not acknowledged by 2 replica"):
            await store.append(KEY, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
        assert time.monotonic() - started < 1.0
        # The master has it (a retry replays it; nothing new is written, so nothing is waited for).
        assert await store.read(KEY) == [step(1)]
        result = await store.append(KEY, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
        assert result.status is AppendStatus.DUPLICATE
        stale = await store.append(KEY, step(1), expected_last_seq=1, max_len=4, ttl_s=TTL_S)
        assert stale.status is AppendStatus.DUPLICATE
    finally:
        await store.close()
        redis_cluster.delete_prefixed(redis_prefix)


async def test_a_sentinel_master_waits_for_its_replicas(
    redis_sentinel: RedisSentinelServers, redis_prefix: str
) -> None:
    store = RedisWindowStore.from_topology(
        redis_sentinel.topology, prefix=redis_prefix, timeout_s=2.0, wait_replicas=2, wait_timeout_s=1.0
    )
    try:
        for seq in (1, 2):
            result = await store.append(
                KEY, step(seq), expected_last_seq=seq - 1 or None, max_len=4, ttl_s=TTL_S
            )
            assert result.status is AppendStatus.APPENDED
        assert await store.replace(KEY, step(2), step(2)) is True
        assert await store.read(KEY) == [step(1), step(2)]
    finally:
        await store.close()


async def test_a_standalone_redis_without_replicas_acknowledges_nothing() -> None:
    with RedisServer() as redis:
        settings = LogicSettings(
            store="redis", redis_url=redis.url, redis_wait_replicas=1, redis_wait_timeout_s=0.02
        )
        store = make_store(settings)
        assert isinstance(store, RedisWindowStore)
        try:
            assert not isinstance(store._client, PipelinedRedis)  # WAIT would block every step's connection
            with pytest.raises(NotReady, match="not acknowledged by 1 replica"):
                await store.append(KEY, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
            assert await store.read(KEY) == [step(1)]
        finally:
            await store.close()


def test_the_wait_is_bounded_under_the_call_bound() -> None:
    assert LogicSettings(redis_wait_replicas=1).redis_wait_timeout_s == 0.05
    with pytest.raises(ValidationError, match="GUARDAD_LOGIC_REDIS_WAIT_TIMEOUT_S"):
        LogicSettings(redis_timeout_s=0.1, redis_wait_timeout_s=0.1)
    with pytest.raises(ValidationError):
        LogicSettings(redis_wait_replicas=-1)


async def test_scripts_are_reloaded_on_the_wait_path(
    redis_cluster: RedisClusterServers, redis_prefix: str
) -> None:
    store = RedisWindowStore.from_topology(
        redis_cluster.topology, prefix=redis_prefix, timeout_s=2.0, wait_replicas=1, wait_timeout_s=1.0
    )
    keys = [SessionKey("t", f"s{i}") for i in range(12)]  # on every master
    try:
        for key in keys:
            await store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
        for port in redis_cluster.primaries():
            with sync_client(port) as client:
                client.script_flush()  # as on a promoted replica that never ran them
        for key in keys:
            result = await store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S)
            assert result.status is AppendStatus.APPENDED
            assert await store.replace(key, step(2), step(2)) is True
    finally:
        await store.close()
        redis_cluster.delete_prefixed(redis_prefix)
