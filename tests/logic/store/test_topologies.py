"""The Redis window store on a real Redis Cluster and a Sentinel-managed master (the contract tests run there
too, through the ``store`` fixture): slots, script reloads, failure semantics, and the settings that pick them."""

from __future__ import annotations

import time

import pytest
from pydantic import ValidationError
from redis.asyncio import BlockingConnectionPool
from redis.asyncio.cluster import RedisCluster
from redis.asyncio.connection import SSLConnection
from redis.asyncio.sentinel import SentinelManagedSSLConnection
from redis.crc import key_slot

from services.core.errors import NotReady
from services.logic.core import make_store
from services.logic.settings import LogicSettings
from services.logic.store import AppendStatus, RedisWindowStore, SessionKey, StoredStep
from services.logic.store.resp_cluster import PipelinedCluster
from services.logic.store.topology import (
    BlockingSentinelConnectionPool,
    RedisTopology,
    SentinelMasterRedis,
    connect_redis,
    parse_address,
)
from tests.redis_server import RedisClusterServers, RedisSentinelServers, free_port, sync_client

TTL_S = 30.0
FAULT_TIMEOUT_S = 0.2
FAULT_BOUND_S = 3.0  # a cluster client tries each seed once; a sentinel client each sentinel


def step(seq: int) -> StoredStep:
    return StoredStep(seq=seq, digest=f"d{seq}", record=f"r{seq}".encode(), decision=f"a{seq}".encode())


# --- cluster ------------------------------------------------------------------------------------------------


async def test_sessions_spread_over_the_masters_each_in_one_slot(
    cluster_store: RedisWindowStore, redis_cluster: RedisClusterServers, redis_prefix: str
) -> None:
    sessions = [SessionKey(f"tenant-{i % 3}", f"veh:{i} {{x}}") for i in range(60)]
    for key in sessions:
        for seq in (1, 2):
            result = await cluster_store.append(
                key, step(seq), expected_last_seq=seq - 1 if seq > 1 else None, max_len=4, ttl_s=TTL_S
            )
            assert result.status is AppendStatus.APPENDED
    for key in sessions:
        assert await cluster_store.read(key) == [step(1), step(2)]
    per_master: dict[int, set[str]] = {}
    for port in redis_cluster.primaries():
        with sync_client(port) as client:
            per_master[port] = {k.decode() for k in client.scan_iter(match=f"{redis_prefix}*")}
            for name in per_master[port]:
                # The server agrees with the client on the slot: the hash tag alone decides it.
                assert client.cluster("KEYSLOT", name) == key_slot(name.encode())
    assert len(per_master) == 3 and all(per_master.values()), {p: len(k) for p, k in per_master.items()}
    assert sorted(k for keys in per_master.values() for k in keys) == sorted(
        map(cluster_store.redis_key, sessions)
    )


async def test_cluster_scripts_are_reloaded_after_a_script_flush(
    cluster_store: RedisWindowStore, redis_cluster: RedisClusterServers
) -> None:
    keys = [SessionKey("t", f"s{i}") for i in range(12)]  # on every master
    for key in keys:
        await cluster_store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
    for port in redis_cluster.primaries():
        with sync_client(port) as client:
            client.script_flush()  # as on a master that restarted or a promoted replica
    for key in keys:
        result = await cluster_store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S)
        assert result.status is AppendStatus.APPENDED
        assert await cluster_store.replace(key, step(2), step(2)) is True


async def test_cluster_clients_have_the_timeouts_and_no_retries(
    cluster_store: RedisWindowStore, cluster_wait_store: RedisWindowStore
) -> None:
    # A plain redis:// cluster: the pipelined client, a connection per master.
    fast = cluster_store._client
    assert isinstance(fast, PipelinedCluster) and fast.timeout_s == 2.0
    assert await cluster_store.ping() is True
    # With WAIT (or TLS): redis-py's cluster client, with the same bound and no retries.
    client = cluster_wait_store._client
    assert isinstance(client, RedisCluster)
    assert client.retry.get_retries() == 0
    kwargs = client.get_connection_kwargs()
    assert kwargs["socket_timeout"] == kwargs["socket_connect_timeout"] == 2.0
    assert await cluster_wait_store.ping() is True


async def test_the_pipelined_cluster_client_follows_a_moved_slot(
    redis_cluster: RedisClusterServers, redis_prefix: str
) -> None:
    """A slot migrated to another master after the client read the map: its MOVED answer is followed (the map
    read again), and the window is read and written on the slot's new owner."""
    store = RedisWindowStore.from_topology(redis_cluster.topology, prefix=redis_prefix, timeout_s=2.0)
    key = SessionKey("t", "moving")
    try:
        assert (
            await store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
        ).status.name == ("APPENDED")
        slot = key_slot(store.redis_key(key).encode())
        source = next(p for p in redis_cluster.primaries() if _serves(p, slot))
        target = next(p for p in redis_cluster.primaries() if p != source)
        _migrate(source, target, slot)
        try:
            assert [s.seq for s in await store.read(key)] == [1]
            result = await store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S)
            assert result.status.name == "APPENDED"
            with sync_client(target) as client:
                assert client.zcard(store.redis_key(key)) == 2
        finally:
            _migrate(target, source, slot)
    finally:
        await store.close()
        redis_cluster.delete_prefixed(redis_prefix)


async def test_the_pipelined_cluster_client_follows_ask_during_a_migration(
    redis_cluster: RedisClusterServers, redis_prefix: str
) -> None:
    """Mid-migration (the key already on the target, the slot still the source's): the source answers ASK,
    the command goes to the target after ASKING."""
    store = RedisWindowStore.from_topology(redis_cluster.topology, prefix=redis_prefix, timeout_s=2.0)
    key = SessionKey("t", "asked")
    try:
        await store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
        slot = key_slot(store.redis_key(key).encode())
        source = next(p for p in redis_cluster.primaries() if _serves(p, slot))
        target = next(p for p in redis_cluster.primaries() if p != source)
        _migrate(source, target, slot, finish=False)
        try:
            assert [s.seq for s in await store.read(key)] == [1]
            result = await store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S)
            assert result.status.name == "APPENDED"
            with sync_client(target) as client:  # the importing node answers for the slot after ASKING
                pipe = client.pipeline(transaction=False)
                pipe.execute_command("ASKING")
                pipe.zcard(store.redis_key(key))
                assert pipe.execute()[-1] == 2
        finally:
            with sync_client(source) as src, sync_client(target) as dst:
                target_id = dst.execute_command("CLUSTER", "MYID")
                for client in (dst, src):  # finish the migration, then give the slot back
                    client.execute_command("CLUSTER", "SETSLOT", slot, "NODE", target_id)
            _migrate(target, source, slot)
    finally:
        await store.close()
        redis_cluster.delete_prefixed(redis_prefix)


def _serves(port: int, slot: int) -> bool:
    with sync_client(port) as client:
        for start, end, master, *_ in client.execute_command("CLUSTER", "SLOTS"):
            if start <= slot <= end:
                return int(master[1]) == port
    return False


def _migrate(source: int, target: int, slot: int, *, finish: bool = True) -> None:
    """Move ``slot`` (and its keys) from master ``source`` to master ``target``, as redis-cli --cluster reshard;
    without ``finish`` the keys are moved but the slot stays migrating (the source answers ASK for them)."""
    with sync_client(source) as src, sync_client(target) as dst:
        source_id, target_id = src.execute_command("CLUSTER", "MYID"), dst.execute_command("CLUSTER", "MYID")
        dst.execute_command("CLUSTER", "SETSLOT", slot, "IMPORTING", source_id)
        src.execute_command("CLUSTER", "SETSLOT", slot, "MIGRATING", target_id)
        while keys := src.execute_command("CLUSTER", "GETKEYSINSLOT", slot, 100):
            src.execute_command("MIGRATE", "127.0.0.1", target, "", 0, 5000, "KEYS", *keys)
        if not finish:
            return
        for client in (dst, src):
            client.execute_command("CLUSTER", "SETSLOT", slot, "NODE", target_id)
    deadline = time.monotonic() + 10
    while not _serves(target, slot) and time.monotonic() < deadline:
        time.sleep(0.05)


async def test_an_unreachable_cluster_is_not_ready_quickly() -> None:
    topology = RedisTopology(
        mode="cluster", cluster_nodes=(f"127.0.0.1:{free_port()}", f"127.0.0.1:{free_port()}")
    )
    async with RedisWindowStore.from_topology(topology, timeout_s=FAULT_TIMEOUT_S) as store:
        for op in (
            store.read(SessionKey("t", "s")),
            store.append(SessionKey("t", "s"), step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S),
        ):
            start = time.monotonic()
            with pytest.raises(NotReady, match="redis window store unavailable"):
                await op
            assert time.monotonic() - start < FAULT_BOUND_S
        assert await store.ping() is False


# --- sentinel -----------------------------------------------------------------------------------------------


async def test_sentinel_store_writes_to_the_master_it_reports(
    sentinel_store: RedisWindowStore, redis_sentinel: RedisSentinelServers
) -> None:
    key = SessionKey("t", "s")
    await sentinel_store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
    with sync_client(redis_sentinel.master.port) as client:
        assert client.exists(sentinel_store.redis_key(key)) == 1
    client = sentinel_store._client
    assert isinstance(client, SentinelMasterRedis)
    pool = client.connection_pool
    assert isinstance(pool, BlockingSentinelConnectionPool) and isinstance(pool, BlockingConnectionPool)
    assert pool.timeout == 2.0  # a step waits for a free connection as long as for a reply
    assert pool.connection_kwargs["retry"].get_retries() == 0
    assert pool.master_address == ("127.0.0.1", redis_sentinel.master.port)


async def test_sentinel_scripts_are_reloaded_after_a_script_flush(
    sentinel_store: RedisWindowStore, redis_sentinel: RedisSentinelServers
) -> None:
    key = SessionKey("t", "s")
    await sentinel_store.append(key, step(1), expected_last_seq=None, max_len=4, ttl_s=TTL_S)
    with sync_client(redis_sentinel.master.port) as client:
        client.script_flush()
    result = await sentinel_store.append(key, step(2), expected_last_seq=1, max_len=4, ttl_s=TTL_S)
    assert result.status is AppendStatus.APPENDED


async def test_unreachable_sentinels_are_not_ready_quickly() -> None:
    topology = RedisTopology(
        mode="sentinel",
        sentinels=(f"127.0.0.1:{free_port()}", f"127.0.0.1:{free_port()}"),
        sentinel_service="m",
    )
    async with RedisWindowStore.from_topology(topology, timeout_s=FAULT_TIMEOUT_S) as store:
        start = time.monotonic()
        with pytest.raises(NotReady, match="redis window store unavailable"):
            await store.read(SessionKey("t", "s"))
        assert time.monotonic() - start < FAULT_BOUND_S
        assert await store.ping() is False


# --- settings -----------------------------------------------------------------------------------------------


async def test_settings_select_the_topology(
    monkeypatch: pytest.MonkeyPatch, redis_cluster: RedisClusterServers, redis_sentinel: RedisSentinelServers
) -> None:
    monkeypatch.setenv("GUARDAD_LOGIC_STORE", "redis")
    monkeypatch.setenv("GUARDAD_LOGIC_REDIS_MODE", "cluster")
    monkeypatch.setenv(
        "GUARDAD_LOGIC_REDIS_CLUSTER_NODES", f" {redis_cluster.nodes[0]} ,{redis_cluster.nodes[1]}"
    )
    settings = LogicSettings()
    assert settings.redis_cluster_nodes == tuple(redis_cluster.nodes[:2])
    async with make_store(settings) as store:
        assert isinstance(store, RedisWindowStore) and isinstance(store._client, PipelinedCluster)
        assert await store.ping() is True

    monkeypatch.delenv("GUARDAD_LOGIC_REDIS_CLUSTER_NODES")
    monkeypatch.setenv("GUARDAD_LOGIC_REDIS_MODE", "sentinel")
    monkeypatch.setenv("GUARDAD_LOGIC_REDIS_SENTINELS", ",".join(redis_sentinel.sentinels))
    monkeypatch.setenv("GUARDAD_LOGIC_REDIS_SENTINEL_SERVICE", redis_sentinel.SERVICE)
    async with make_store(LogicSettings()) as store:
        assert isinstance(store, RedisWindowStore) and isinstance(store._client, SentinelMasterRedis)
        assert await store.ping() is True


@pytest.mark.parametrize(
    ("env", "named"),
    [
        ({"REDIS_MODE": "cluster"}, "GUARDAD_LOGIC_REDIS_CLUSTER_NODES is required"),
        ({"REDIS_MODE": "cluster", "REDIS_CLUSTER_NODES": "a:1,b:x"}, "'b:x' is not host:port"),
        ({"REDIS_MODE": "cluster", "REDIS_CLUSTER_NODES": "::1:6379"}, "IPv6 address as \\[address\\]:port"),
        ({"REDIS_MODE": "cluster", "REDIS_CLUSTER_NODES": "a:1", "REDIS_URL": "redis://a/2"}, "database 0"),
        (
            {"REDIS_MODE": "cluster", "REDIS_CLUSTER_NODES": "a:1", "REDIS_URL": "unix:///r.sock"},
            "redis:// or",
        ),
        ({"REDIS_CLUSTER_NODES": "a:1"}, "GUARDAD_LOGIC_REDIS_MODE is not cluster"),
        ({"REDIS_MODE": "sentinel"}, "GUARDAD_LOGIC_REDIS_SENTINELS is required"),
        (
            {"REDIS_MODE": "sentinel", "REDIS_SENTINELS": "a"},
            "GUARDAD_LOGIC_REDIS_SENTINEL_SERVICE is required",
        ),
        ({"REDIS_MODE": "cluster", "REDIS_CLUSTER_NODES": "a:1", "REDIS_SENTINELS": "a"}, "is not sentinel"),
        ({"REDIS_MODE": "raft"}, "redis_mode"),
    ],
)
def test_invalid_topologies_are_settings_errors(
    monkeypatch: pytest.MonkeyPatch, env: dict[str, str], named: str
) -> None:
    for name, value in env.items():
        monkeypatch.setenv(f"GUARDAD_LOGIC_{name}", value)
    monkeypatch.setenv("GUARDAD_LOGIC_REDIS_SENTINEL_PASSWORD", "s3cret")
    with pytest.raises(ValidationError, match=named) as info:
        LogicSettings()
    assert "s3cret" not in str(info.value)


def test_addresses_parse_with_default_ports() -> None:
    assert parse_address("redis-0", 6379, "X") == ("redis-0", 6379)
    assert parse_address(" 10.0.0.1:7000 ", 6379, "X") == ("10.0.0.1", 7000)
    assert parse_address("[::1]:7001", 6379, "X") == ("::1", 7001)
    assert parse_address("[::1]", 26379, "X") == ("::1", 26379)
    for bad in ("", ":1", "a:0", "a:70000", "[::1", "[::1]x"):
        with pytest.raises(ValueError, match="X"):
            parse_address(bad, 6379, "X")


async def test_tls_and_credentials_come_from_the_url() -> None:
    url = "rediss://user:p%40ss@ignored:1/0?ssl_cert_reqs=none"
    cluster = connect_redis(
        RedisTopology(url, mode="cluster", cluster_nodes=("a:7000",)), timeout_s=0.1, max_connections=4
    )
    kwargs = cluster.get_connection_kwargs()
    assert kwargs["connection_class"] is SSLConnection and kwargs["ssl_cert_reqs"] == "none"
    assert (kwargs["username"], kwargs["password"]) == ("user", "p@ss")
    await cluster.aclose()
    sentinel = connect_redis(
        RedisTopology(url, mode="sentinel", sentinels=("s",), sentinel_service="m", sentinel_password="sp"),
        timeout_s=0.1,
        max_connections=4,
    )
    assert isinstance(sentinel, SentinelMasterRedis)
    pool = sentinel.connection_pool
    assert pool.connection_class is SentinelManagedSSLConnection
    assert (pool.connection_kwargs["username"], pool.connection_kwargs["password"]) == ("user", "p@ss")
    assert isinstance(pool, BlockingSentinelConnectionPool)
    (sentinel_client,) = pool.sentinel_manager.sentinels
    sentinel_kwargs = sentinel_client.connection_pool.connection_kwargs
    assert sentinel_kwargs["password"] == "sp" and sentinel_kwargs["ssl_cert_reqs"] == "none"
    await sentinel.aclose()
