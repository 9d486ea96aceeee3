"""Session-wide Redis topologies (tests/redis_server.py), started once for every test that asks for them and
stopped at the end of the session; skipped only when no redis-server can be installed. The fake model
endpoint, one per test module. And tracing on for a test, its finished spans in memory."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from opentelemetry.sdk.trace.export import SimpleSpanProcessor
from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

from services.core import tracing
from tests.redis_server import RedisClusterServers, RedisSentinelServers, redis_server_binary
from tests.revision.fake_openai import FakeOpenAI


def _require_redis_server() -> None:
    try:
        redis_server_binary()
    except RuntimeError as exc:
        pytest.skip(f"no redis-server for the topology tests: {exc}")


@pytest.fixture(scope="session")
def redis_cluster() -> Iterator[RedisClusterServers]:
    """A Redis Cluster, 3 masters + 3 replicas, on free loopback ports."""
    _require_redis_server()
    with RedisClusterServers() as cluster:
        yield cluster


@pytest.fixture(scope="session")
def redis_sentinel() -> Iterator[RedisSentinelServers]:
    """A master, 2 replicas and 3 sentinels, on free loopback ports."""
    _require_redis_server()
    with RedisSentinelServers() as sentinel:
        yield sentinel


@pytest.fixture(scope="module")
def fake_openai() -> Iterator[FakeOpenAI]:
    """A fake OpenAI-compatible model endpoint (tests/revision/fake_openai.py) on a free port, one per test module
    (its requests are kept per session id, so a module's tests may count them)."""
    server = FakeOpenAI()
    server.start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def spans() -> Iterator[InMemorySpanExporter]:
    """Tracing on for the test (services/core/tracing.py), every finished span in memory."""
    exporter = InMemorySpanExporter()
    tracing.enable(SimpleSpanProcessor(exporter))
    try:
        yield exporter
    finally:
        tracing.shutdown()
