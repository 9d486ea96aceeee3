"""The inspector's Redis history on a real Redis Cluster and a Sentinel-managed master: every script and
multi-key command stays in one slot (a CROSSSLOT error would fail these), scripts reload, live entries reach
a watcher on another client, and the settings pick the logic's topology."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest
from redis.asyncio import Redis
from redis.asyncio.cluster import RedisCluster
from redis.crc import key_slot

from services.gateway.history import (
    FrameOverlay,
    HistoryEntry,
    HistoryLimits,
    HistoryRecord,
    RedisDecisionHistory,
    StoredFrame,
)
from services.gateway.inspector import Inspector
from services.gateway.metrics import GatewayMetrics
from services.gateway.settings import GatewaySettings
from services.logic.settings import LogicSettings
from services.logic.store.base import SessionKey
from services.logic.store.topology import RedisTopology, SentinelMasterRedis
from tests.gateway.test_inspector import _entry
from tests.redis_server import (
    RedisClusterServers,
    RedisSentinelServers,
    delete_prefixed,
    sync_client,
    unique_prefix,
)

LIMITS = HistoryLimits(max_decisions=3, max_frames=2, max_sessions=6, ttl_s=30.0)


class Deployed:
    """A topology, a key prefix of the test's own, and the ports of the masters holding its keys."""

    def __init__(self, topology: RedisTopology, masters: list[int]) -> None:
        self.topology = topology
        self.masters = masters
        self.prefix = unique_prefix()

    def history(self, limits: HistoryLimits = LIMITS) -> RedisDecisionHistory:
        return RedisDecisionHistory.from_topology(self.topology, limits, prefix=self.prefix, timeout_s=2.0)

    def keys(self) -> dict[int, list[str]]:
        found: dict[int, list[str]] = {}
        for port in self.masters:
            with sync_client(port) as client:
                found[port] = sorted(k.decode() for k in client.scan_iter(match=f"{self.prefix}*"))
        return found


@pytest.fixture(params=["cluster", "sentinel"])
async def deployed(request: pytest.FixtureRequest) -> AsyncIterator[Deployed]:
    if request.param == "cluster":
        cluster: RedisClusterServers = request.getfixturevalue("redis_cluster")
        target = Deployed(cluster.topology, cluster.primaries())
        yield target
        cluster.delete_prefixed(target.prefix)
    else:
        sentinel: RedisSentinelServers = request.getfixturevalue("redis_sentinel")
        target = Deployed(sentinel.topology, [sentinel.master.port])
        yield target
        await delete_prefixed(sentinel.master.url, target.prefix)


async def test_history_keeps_its_caps_and_each_session_in_one_slot(deployed: Deployed) -> None:
    history = deployed.history()
    try:
        overlay = FrameOverlay(seq=0, media_type="image/png", image_stored=True, image_bytes=4)
        sessions = [f"car-{i}" for i in range(6)]
        for seq in range(1, 6):
            records = [
                HistoryRecord(
                    "ac:me",
                    _entry(seq, sid),
                    StoredFrame(overlay.model_copy(update={"seq": seq}), b"i%d" % seq),
                )
                for sid in sessions
            ]
            assert await history.record_many(records) == [None] * len(records)
        for sid in sessions:
            assert [e.seq for e in await history.decisions("ac:me", sid, 100)] == [3, 4, 5]
            stored = await history.frame("ac:me", sid, 5)
            assert stored is not None and stored.image == b"i5"
            assert await history.frame("ac:me", sid, 3) is None
        summaries = await history.sessions("ac:me", 10)
        assert sorted(s.session_id for s in summaries) == sessions
        assert all((s.steps, s.violations, s.last_seq) == (5, 3, 5) for s in summaries)

        keys = deployed.keys()
        every = [k for found in keys.values() for k in found]
        for sid in sessions:
            tag = SessionKey("ac:me", sid).hash_tag
            mine = [k for k in every if tag in k]
            assert len(mine) == 3, mine  # decisions, frames, summary
            assert len({key_slot(k.encode()) for k in mine}) == 1
            assert sum(1 for found in keys.values() if set(mine) <= set(found)) == 1  # on one master
        if len(deployed.masters) > 1:
            assert sum(1 for found in keys.values() if found) > 1  # the sessions are spread out

        # Pushing sessions out of the index forgets them (a delete of a session's keys, in its slot).
        await history.record("ac:me", _entry(1, "car-new"), None)
        assert len(await history.sessions("ac:me", 10)) == LIMITS.max_sessions
        await history.forget("ac:me", "car-new")
        assert "car-new" not in {s.session_id for s in await history.sessions("ac:me", 10)}
        assert await history.decisions("ac:me", "car-new", 10) == []
    finally:
        await history.close()


async def test_history_reloads_its_scripts_on_every_master(deployed: Deployed) -> None:
    history = deployed.history(HistoryLimits(max_sessions=100, ttl_s=30.0))
    try:
        records = [HistoryRecord("acme", _entry(1, f"car-{i}"), None) for i in range(12)]
        assert await history.record_many(records) == [None] * 12
        for port in deployed.masters:
            with sync_client(port) as client:
                client.script_flush()  # a restarted master or a promoted replica has none
        again = [HistoryRecord("acme", _entry(2, f"car-{i}"), None) for i in range(12)]
        assert await history.record_many(again) == [None] * 12
        for i in range(12):
            assert [e.seq for e in await history.decisions("acme", f"car-{i}", 10)] == [1, 2]
    finally:
        await history.close()


async def test_live_entries_reach_a_watcher_on_another_client(deployed: Deployed) -> None:
    writer, watcher = deployed.history(), deployed.history()
    received: asyncio.Queue[tuple[SessionKey, HistoryEntry]] = asyncio.Queue()
    try:
        await watcher.start_events(lambda key, entry: received.put_nowait((key, entry)))
        watched = [SessionKey("acme", "car-1"), SessionKey("rival", "car-9")]  # two slots
        for key in watched:
            await watcher.watch(key)
        seen: dict[SessionKey, int] = {}
        # SUBSCRIBE is sent without waiting for its reply: record until an entry of each session comes through.
        for seq in range(1, 60):
            for key in watched:
                await writer.record(key.tenant, _entry(seq, key.session), None)
            try:
                while True:
                    key, entry = await asyncio.wait_for(received.get(), 0.1)
                    seen[key] = entry.seq
            except TimeoutError:
                pass
            if len(seen) == len(watched):
                break
        assert set(seen) == set(watched)
        await writer.record("acme", _entry(100, "car-2"), None)  # not watched
        await watcher.unwatch(watched[0])
        await writer.record("acme", _entry(101, "car-1"), None)  # no longer watched
        await writer.record("rival", _entry(102, "car-9"), None)
        key, entry = await asyncio.wait_for(received.get(), 5.0)
        while entry.seq < 100:  # late deliveries of the loop above
            key, entry = await asyncio.wait_for(received.get(), 5.0)
        assert (key, entry.seq) == (watched[1], 102)
    finally:
        await writer.close()
        await watcher.close()


async def test_the_inspector_uses_the_logic_topology_unless_given_a_url(
    redis_cluster: RedisClusterServers, redis_sentinel: RedisSentinelServers
) -> None:
    cluster = LogicSettings(
        store="redis", redis_mode="cluster", redis_cluster_nodes=tuple(redis_cluster.nodes)
    )
    sentinel = LogicSettings(
        redis_mode="sentinel",
        redis_sentinels=tuple(redis_sentinel.sentinels),
        redis_sentinel_service="guardad-test",
    )
    for logic, client_type in ((cluster, RedisCluster), (sentinel, SentinelMasterRedis)):
        for gateway, expected in (
            (GatewaySettings(history_store="auto" if logic.store == "redis" else "redis"), client_type),
            (GatewaySettings(history_store="redis", history_redis_url=redis_sentinel.master.url), Redis),
        ):
            inspector = Inspector.from_settings(gateway, GatewayMetrics(), logic)
            assert inspector is not None and isinstance(inspector.history, RedisDecisionHistory)
            assert type(inspector.history._client) is expected
            assert await inspector.history.ping() is True
            await inspector.close()
