"""Which Redis deployment to use (standalone, Cluster or Sentinel) and a redis-py client for it.

Every client built here has the same failure semantics: each call is bounded by the socket timeouts, and
nothing is retried (a retry would stretch a failure far past the timeout and could run a script twice).
Cluster redirections (MOVED, ASK) are still followed: the node that answers one has not run the command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal
from urllib.parse import urlsplit

from redis.asyncio import BlockingConnectionPool, Redis
from redis.asyncio.cluster import ClusterNode, RedisCluster
from redis.asyncio.connection import SSLConnection, parse_url
from redis.asyncio.retry import Retry
from redis.asyncio.sentinel import Sentinel, SentinelConnectionPool
from redis.backoff import NoBackoff

RedisMode = Literal["standalone", "cluster", "sentinel"]
RedisClient = Redis | RedisCluster

DEFAULT_PORT = 6379
DEFAULT_SENTINEL_PORT = 26379


@dataclass(frozen=True, slots=True)
class RedisTopology:
    """Where Redis is. ``url`` is the server in standalone mode; in cluster and sentinel mode only its scheme
    (``rediss://`` for TLS), credentials, database (sentinel) and query options (TLS files) are used, and the
    servers come from ``cluster_nodes`` (seeds; the rest are discovered) or ``sentinels`` + ``sentinel_service``.
    Invalid combinations raise ValueError naming the setting to fix."""

    url: str = field(default="redis://127.0.0.1:6379/0", repr=False)  # may hold a password
    mode: RedisMode = "standalone"
    cluster_nodes: tuple[str, ...] = ()
    sentinels: tuple[str, ...] = ()
    sentinel_service: str = ""
    sentinel_password: str = field(default="", repr=False)  # the sentinels' own; empty: they need none

    def __post_init__(self) -> None:
        scheme = urlsplit(self.url).scheme
        if self.mode not in ("standalone", "cluster", "sentinel"):
            raise ValueError(
                f"GUARDAD_LOGIC_REDIS_MODE must be standalone, cluster or sentinel, not {self.mode!r}"
            )
        if self.mode != "cluster" and self.cluster_nodes:
            raise ValueError(
                "GUARDAD_LOGIC_REDIS_CLUSTER_NODES is set but GUARDAD_LOGIC_REDIS_MODE is not cluster"
            )
        if self.mode != "sentinel" and (self.sentinels or self.sentinel_service):
            raise ValueError(
                "GUARDAD_LOGIC_REDIS_SENTINELS / _SENTINEL_SERVICE are set but GUARDAD_LOGIC_REDIS_MODE is not "
                "sentinel"
            )
        if self.mode == "standalone":
            return
        if scheme not in ("redis", "rediss"):
            raise ValueError(
                f"GUARDAD_LOGIC_REDIS_URL must be redis:// or rediss:// in {self.mode} mode (it gives the "
                f"credentials and TLS options), not {scheme}://"
            )
        if self.mode == "cluster":
            if not self.cluster_nodes:
                raise ValueError(
                    "GUARDAD_LOGIC_REDIS_CLUSTER_NODES is required in cluster mode: seed nodes as host:port,host:port"
                )
            for node in self.cluster_nodes:
                parse_address(node, DEFAULT_PORT, "GUARDAD_LOGIC_REDIS_CLUSTER_NODES")
            if parse_url(self.url).get("db", 0) != 0:
                raise ValueError(
                    "GUARDAD_LOGIC_REDIS_URL must name database 0 in cluster mode (a cluster has no other)"
                )
        else:
            if not self.sentinels:
                raise ValueError(
                    "GUARDAD_LOGIC_REDIS_SENTINELS is required in sentinel mode: host:port,host:port"
                )
            for sentinel in self.sentinels:
                parse_address(sentinel, DEFAULT_SENTINEL_PORT, "GUARDAD_LOGIC_REDIS_SENTINELS")
            if not self.sentinel_service:
                raise ValueError(
                    "GUARDAD_LOGIC_REDIS_SENTINEL_SERVICE is required in sentinel mode: the monitored master's name"
                )


def parse_address(address: str, default_port: int, setting: str) -> tuple[str, int]:
    """``host:port`` (``[v6]:port``; the port may be left out) as a pair; ValueError naming ``setting``."""
    text = address.strip()
    host, port = text, str(default_port)
    if text.startswith("["):
        host, sep, rest = text[1:].partition("]")
        if not sep or (rest and not rest.startswith(":")):
            raise ValueError(f"{setting}: {address!r} is not host:port")
        if rest:
            port = rest[1:]
    elif text.count(":") == 1:
        host, port = text.split(":")
    elif ":" in text:
        raise ValueError(f"{setting}: write an IPv6 address as [address]:port, not {address!r}")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise ValueError(f"{setting}: {address!r} is not host:port")
    return host, int(port)


def connect_redis(
    topology: RedisTopology,
    *,
    timeout_s: float,
    connect_timeout_s: float | None = None,
    max_connections: int,
) -> RedisClient:
    """A redis-py client for ``topology``, connecting lazily. ``timeout_s`` bounds each reply and the wait for
    a pooled connection (standalone, sentinel; a cluster node's pool fails at once when full);
    ``connect_timeout_s`` (default: ``timeout_s``) bounds opening a connection. ``max_connections`` sizes
    the pool (per node in a cluster)."""
    connect_timeout = connect_timeout_s if connect_timeout_s is not None else timeout_s
    common: dict[str, Any] = {
        "socket_timeout": timeout_s,
        "socket_connect_timeout": connect_timeout,
        # No retries, explicitly (redis-py retries by default, with backoff).
        "retry": Retry(NoBackoff(), 0),
    }
    if topology.mode == "standalone":
        pool = BlockingConnectionPool.from_url(
            topology.url, max_connections=max_connections, timeout=timeout_s, **common
        )  # the pool still replaces dead connections before handing them out
        return Redis.from_pool(pool)
    options: dict[str, Any] = dict(parse_url(topology.url))
    tls = options.pop("connection_class", None) is SSLConnection
    options.pop("host", None)
    options.pop("port", None)
    if topology.mode == "cluster":
        options.pop("db", None)
        nodes = [ClusterNode(*parse_address(n, DEFAULT_PORT, "cluster node")) for n in topology.cluster_nodes]
        return RedisCluster(
            startup_nodes=nodes, ssl=tls, max_connections=max_connections, **common, **options
        )
    sentinel_options: dict[str, Any] = {
        **common,
        **{k: v for k, v in options.items() if k.startswith("ssl_")},
        "ssl": tls,
    }
    if topology.sentinel_password:
        sentinel_options["password"] = topology.sentinel_password
    sentinel = Sentinel(
        [parse_address(s, DEFAULT_SENTINEL_PORT, "sentinel") for s in topology.sentinels],
        sentinel_kwargs=sentinel_options,
    )
    client: Redis = sentinel.master_for(
        topology.sentinel_service,
        redis_class=SentinelMasterRedis,
        connection_pool_class=BlockingSentinelConnectionPool,
        max_connections=max_connections,
        timeout=timeout_s,
        ssl=tls,
        **common,
        **options,
    )
    return client


class BlockingSentinelConnectionPool(SentinelConnectionPool, BlockingConnectionPool):  # type: ignore[misc]
    """The master's connections, found through Sentinel, in a pool that waits (``timeout``) for a free
    connection when all are in use, as the standalone pool does, instead of failing at once."""


class SentinelMasterRedis(Redis):
    """The master's client; closing it also closes its connections to the sentinels."""

    async def aclose(self, close_connection_pool: bool | None = None) -> None:
        pool = self.connection_pool
        await super().aclose(close_connection_pool)
        if isinstance(pool, SentinelConnectionPool):
            await pool.sentinel_manager.aclose()
