"""Fixtures: a real Redis (see tests/redis_server.py) with a unique key prefix per test, and ``store``, which
runs a test once per :class:`WindowStore` implementation. Shared by the store and logic-core tests."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator

import pytest

from services.logic.store import MemoryWindowStore, RedisWindowStore, WindowStore
from tests.redis_server import RedisServer, delete_prefixed, ensure_redis_url, unique_prefix

# Generous: these tests check behaviour, not latency, and must not flake on a loaded CI machine. The fault
# tests use their own short timeouts.
TEST_TIMEOUT_S = 2.0


@pytest.fixture(scope="session")
def redis_url() -> str:
    return ensure_redis_url()


@pytest.fixture
def redis_prefix() -> str:
    return unique_prefix()


@pytest.fixture
async def redis_store(redis_url: str, redis_prefix: str) -> AsyncIterator[RedisWindowStore]:
    store = RedisWindowStore.from_url(redis_url, prefix=redis_prefix, timeout_s=TEST_TIMEOUT_S)
    try:
        yield store
    finally:
        await store.close()
        await delete_prefixed(redis_url, redis_prefix)


@pytest.fixture
async def memory_store() -> AsyncIterator[MemoryWindowStore]:
    async with MemoryWindowStore() as store:
        yield store


@pytest.fixture(params=["memory", "redis"])
def store(request: pytest.FixtureRequest) -> WindowStore:
    """Each implementation in turn; the Redis one is set up only for its own run."""
    impl: WindowStore = request.getfixturevalue(f"{request.param}_store")
    return impl


@pytest.fixture
def private_redis() -> Iterator[RedisServer]:
    """A Redis of the test's own, free to kill, pause and restart."""
    with RedisServer() as server:
        yield server
