"""The store contract tests (test_memory.py) run against a Redis Cluster and a Sentinel-managed master too (the
``store`` fixture here widens the one of tests/logic/conftest.py for this folder only), with and without WAIT
for the replicas after each write."""

from __future__ import annotations

from collections.abc import AsyncIterator

import pytest

from services.logic.store import RedisWindowStore, WindowStore
from tests.logic.conftest import TEST_TIMEOUT_S
from tests.redis_server import RedisClusterServers, RedisSentinelServers, delete_prefixed

WAIT_TIMEOUT_S = 1.0  # generous: a busy machine's replica may be slow to acknowledge


@pytest.fixture
async def cluster_store(
    redis_cluster: RedisClusterServers, redis_prefix: str
) -> AsyncIterator[RedisWindowStore]:
    store = RedisWindowStore.from_topology(
        redis_cluster.topology, prefix=redis_prefix, timeout_s=TEST_TIMEOUT_S
    )
    try:
        yield store
    finally:
        await store.close()
        redis_cluster.delete_prefixed(redis_prefix)


@pytest.fixture
async def cluster_wait_store(
    redis_cluster: RedisClusterServers, redis_prefix: str
) -> AsyncIterator[RedisWindowStore]:
    """Every write followed by WAIT for the slot's replica (GUARDAD_LOGIC_REDIS_WAIT_REPLICAS=1)."""
    store = RedisWindowStore.from_topology(
        redis_cluster.topology,
        prefix=redis_prefix,
        timeout_s=TEST_TIMEOUT_S,
        wait_replicas=1,
        wait_timeout_s=WAIT_TIMEOUT_S,
    )
    try:
        yield store
    finally:
        await store.close()
        redis_cluster.delete_prefixed(redis_prefix)


@pytest.fixture
async def sentinel_store(
    redis_sentinel: RedisSentinelServers, redis_prefix: str
) -> AsyncIterator[RedisWindowStore]:
    store = RedisWindowStore.from_topology(
        redis_sentinel.topology, prefix=redis_prefix, timeout_s=TEST_TIMEOUT_S
    )
    try:
        yield store
    finally:
        await store.close()
        await delete_prefixed(redis_sentinel.master.url, redis_prefix)


@pytest.fixture
async def sentinel_wait_store(
    redis_sentinel: RedisSentinelServers, redis_prefix: str
) -> AsyncIterator[RedisWindowStore]:
    """Every write followed by WAIT for both replicas."""
    store = RedisWindowStore.from_topology(
        redis_sentinel.topology,
        prefix=redis_prefix,
        timeout_s=TEST_TIMEOUT_S,
        wait_replicas=2,
        wait_timeout_s=WAIT_TIMEOUT_S,
    )
    try:
        yield store
    finally:
        await store.close()
        await delete_prefixed(redis_sentinel.master.url, redis_prefix)


@pytest.fixture(params=["memory", "redis", "cluster", "sentinel", "cluster_wait", "sentinel_wait"])
def store(request: pytest.FixtureRequest) -> WindowStore:
    """Each implementation and Redis topology in turn; each is set up only for its own runs."""
    impl: WindowStore = request.getfixturevalue(f"{request.param}_store")
    return impl
