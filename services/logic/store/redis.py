"""Redis window store: shared by every replica; one session lives on one Redis Cluster slot.

A standalone server at a plain ``redis://`` URL is served by the project's pipelined client (:mod:`.resp`:
one connection, no pool; a measured fifth of a decision's CPU went to redis-py's layers); a TLS URL, a
Cluster, a Sentinel-managed master (:mod:`.topology`) or a client passed in go through redis-py.

Key layout: ``{prefix}{tenant:session}:window``, a sorted set whose members are packed steps scored by seq.
The braces are a Cluster hash tag (tenant and session are escaped so the tag is unambiguous). A step is one
member, so it is written and read whole; the window's newest member is the last seq ever accepted (trimming
drops the oldest only), so a single key per session is enough, and every script touches that one key.

Durability: Redis replicates asynchronously, so a master that dies can take its last writes with it (the
replica promoted in its place never saw them). With ``wait_replicas`` > 0 every write is followed, on the
same connection, by ``WAIT wait_replicas timeout``; a write not acknowledged by that many replicas in time
raises :class:`NotReady` (the step is then answered degraded, so an answer that is not degraded names a step
held by at least that many replicas). It costs one replica round trip per step and turns a lagging replica
into degraded answers; redis-py's clients are used for it (the pipelined client shares one connection among
all steps, and WAIT blocks a connection until it returns).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, NoReturn

from redis import exceptions as rx
from redis.asyncio import Redis
from redis.asyncio.cluster import RedisCluster
from redis.exceptions import NoScriptError, ResponseError

from services.core.errors import InvalidInput, NotReady
from services.logic.store.base import (
    AppendResult,
    AppendStatus,
    SessionKey,
    StoredStep,
    WindowStore,
    check_append_args,
)
from services.logic.store.resp import LuaScript, PipelinedRedis, RespError, RespUnavailable
from services.logic.store.resp_cluster import PipelinedCluster
from services.logic.store.topology import DEFAULT_PORT, RedisTopology, connect_redis, parse_address

# Errors that mean "Redis cannot serve now" (the caller degrades). Anything else (a WRONGTYPE key, a script
# error) is a bug and propagates as is.
REDIS_UNAVAILABLE: tuple[type[BaseException], ...] = (
    rx.ConnectionError,  # refused, reset, pool exhausted, LOADING, max clients
    rx.TimeoutError,
    rx.ClusterError,  # CLUSTERDOWN, MASTERDOWN, redirections exhausted
    rx.RedisClusterUnreachableError,  # no node of the cluster answers
    rx.SlotNotCoveredError,  # the slot's master is gone and no replica took over yet
    rx.ReadOnlyError,  # a replica promoted away from us mid-failover
    rx.OutOfMemoryError,
    rx.TryAgainError,
    OSError,
    RespUnavailable,
)
# Error replies of the pipelined client that mean "cannot serve now", as redis-py's errors above do (a wrong
# or missing password included: readiness then fails); any other error reply is a bug.
_UNAVAILABLE_REPLIES = frozenset(
    {
        "LOADING",
        "READONLY",
        "OOM",
        "TRYAGAIN",
        "MASTERDOWN",
        "CLUSTERDOWN",
        "BUSY",
        "NOAUTH",
        "WRONGPASS",
        "NOPERM",
    }
)

# KEYS[1]: the window. ARGV: seq, packed step, header length, expected last seq ('' = empty window),
# max_len, ttl in ms, expected last step's packed header ('' = not checked). Returns {status, stored member or false, window's last seq or false}.
_APPEND_LUA = """
local key = KEYS[1]
local seq = tonumber(ARGV[1])
local top = redis.call('ZRANGE', key, -1, -1, 'WITHSCORES')
local last = false
if top[2] then last = tonumber(top[2]) end
local same = redis.call('ZRANGEBYSCORE', key, ARGV[1], ARGV[1])
if same[1] then
  local head = tonumber(ARGV[3])
  if string.sub(same[1], 1, head) == string.sub(ARGV[2], 1, head) then
    return {'DUPLICATE', same[1], last}
  end
  return {'SEQ_CONFLICT', same[1], last}
end
if last and seq <= last then
  return {'STALE', false, last}
end
local expected = false
if ARGV[4] ~= '' then expected = tonumber(ARGV[4]) end
if expected ~= last then
  return {'RACED', false, last}
end
if ARGV[7] ~= '' and top[1] and string.sub(top[1], 1, #ARGV[7]) ~= ARGV[7] then
  return {'RACED', false, last}
end
redis.call('ZADD', key, ARGV[1], ARGV[2])
local size = redis.call('ZCARD', key)
local max_len = tonumber(ARGV[5])
if size > max_len then
  redis.call('ZREMRANGEBYRANK', key, 0, size - max_len - 1)
end
redis.call('PEXPIRE', key, ARGV[6])
return {'APPENDED', false, seq}
"""
_APPEND = LuaScript(_APPEND_LUA)


# KEYS[1]: the window. ARGV: the stored member to replace, its seq, the new member. 1 if swapped, else 0.
_REPLACE_LUA = """
if not redis.call('ZSCORE', KEYS[1], ARGV[1]) then
  return 0
end
redis.call('ZREM', KEYS[1], ARGV[1])
redis.call('ZADD', KEYS[1], ARGV[2], ARGV[3])
return 1
"""
_REPLACE = LuaScript(_REPLACE_LUA)


class RedisWindowStore(WindowStore):
    """Window store in Redis (standalone, Sentinel or Cluster client). One round trip per read and append.

    Every call is bounded by the client's socket timeouts; failures raise :class:`NotReady`. The pool
    reconnects on the next call, so the store works again as soon as Redis is back.
    """

    dependency = "redis"

    def __init__(
        self,
        client: Redis | RedisCluster | PipelinedRedis | PipelinedCluster,
        *,
        prefix: str = "guardad:",
        owns_client: bool = True,
        wait_replicas: int = 0,
        wait_timeout_s: float = 0.05,
    ) -> None:
        if "{" in prefix or "}" in prefix:
            raise InvalidInput(f"key prefix must not contain braces (they delimit the hash tag): {prefix!r}")
        if wait_replicas < 0 or wait_timeout_s <= 0:
            raise InvalidInput("wait_replicas must be >= 0 and wait_timeout_s > 0")
        if wait_replicas and isinstance(client, _PIPELINED):
            raise InvalidInput(
                "WAIT needs a redis-py client (it blocks the pipelined client's one connection)"
            )
        self._client = client
        self._prefix = prefix
        self._owns_client = owns_client
        self._wait_replicas = wait_replicas
        self._wait_ms = max(1, round(wait_timeout_s * 1000))  # WAIT's 0 would mean "forever"
        # EVALSHA, with SCRIPT LOAD and a second try when the server answers NOSCRIPT (restart, failover).
        self._scripts = {"append": _APPEND, "replace": _REPLACE}
        if not isinstance(client, _PIPELINED):
            self._registered = {name: client.register_script(s.source) for name, s in self._scripts.items()}

    @classmethod
    def from_url(
        cls,
        url: str,
        *,
        prefix: str = "guardad:",
        timeout_s: float = 0.05,
        connect_timeout_s: float | None = None,
        max_connections: int = 64,
        wait_replicas: int = 0,
        wait_timeout_s: float = 0.05,
    ) -> RedisWindowStore:
        """A store on the standalone Redis at ``url``; see :meth:`from_topology`."""
        return cls.from_topology(
            RedisTopology(url),
            prefix=prefix,
            timeout_s=timeout_s,
            connect_timeout_s=connect_timeout_s,
            max_connections=max_connections,
            wait_replicas=wait_replicas,
            wait_timeout_s=wait_timeout_s,
        )

    @classmethod
    def from_topology(
        cls,
        topology: RedisTopology,
        *,
        prefix: str = "guardad:",
        timeout_s: float = 0.05,
        connect_timeout_s: float | None = None,
        max_connections: int = 64,
        wait_replicas: int = 0,
        wait_timeout_s: float = 0.05,
    ) -> RedisWindowStore:
        """A store with its own connection(s). ``timeout_s`` bounds each call (and, with redis-py, the wait for
        a pooled connection); ``connect_timeout_s`` (default: ``timeout_s``) bounds opening a connection.
        ``max_connections`` sizes redis-py's pool (per node in a cluster; unused by the pipelined client).
        ``wait_replicas`` > 0: each write waits (``wait_timeout_s`` at most) for that many replicas to
        acknowledge it (see the module's docstring)."""
        if not wait_replicas and topology.mode in ("standalone", "cluster"):
            pipelined = pipelined_client(topology, timeout_s=timeout_s, connect_timeout_s=connect_timeout_s)
            if pipelined is not None:
                return cls(pipelined, prefix=prefix)
        client = connect_redis(
            topology,
            timeout_s=timeout_s,
            connect_timeout_s=connect_timeout_s,
            max_connections=max_connections,
        )
        return cls(client, prefix=prefix, wait_replicas=wait_replicas, wait_timeout_s=wait_timeout_s)

    def redis_key(self, key: SessionKey) -> str:
        """The Redis key holding ``key``'s window."""
        return f"{self._prefix}{key.hash_tag}:window"

    async def read(self, key: SessionKey) -> list[StoredStep]:
        try:
            if isinstance(self._client, _PIPELINED):
                members: list[bytes] = await self._client.execute("ZRANGE", self.redis_key(key), 0, -1)
            else:
                members = await self._client.zrange(self.redis_key(key), 0, -1)  # type: ignore[assignment]
        except REDIS_UNAVAILABLE as exc:
            _unavailable("read", exc)
        except RespError as exc:
            _reply_error("read", exc)
        return [_unpack(member) for member in members]

    async def append(
        self,
        key: SessionKey,
        step: StoredStep,
        *,
        expected_last_seq: int | None,
        max_len: int,
        ttl_s: float,
        expected_last_digest: str | None = None,
    ) -> AppendResult:
        check_append_args(expected_last_seq, max_len, ttl_s)
        packed, head_len = _pack(step)
        expected_head = b""
        if expected_last_digest is not None and expected_last_seq is not None:
            expected_head = _head(expected_last_seq, expected_last_digest)
        args = (
            step.seq,
            packed,
            head_len,
            "" if expected_last_seq is None else expected_last_seq,
            max_len,
            max(1, round(ttl_s * 1000)),
            expected_head,
        )
        reply = await self._write("append", self.redis_key(key), args, wrote=lambda r: r[0] == b"APPENDED")
        status, existing, last_seq = reply
        return AppendResult(
            AppendStatus(status.decode()),
            None if existing is None else _unpack(existing),
            None if last_seq is None else int(last_seq),
        )

    async def replace(self, key: SessionKey, previous: StoredStep, new: StoredStep) -> bool:
        if new.seq != previous.seq:
            raise InvalidInput("a replacement keeps the seq of the step it replaces")
        args = (_pack(previous)[0], new.seq, _pack(new)[0])
        return bool(await self._write("replace", self.redis_key(key), args, wrote=bool))

    async def reset(self, key: SessionKey) -> bool:
        try:
            if isinstance(self._client, _PIPELINED):
                deleted = await self._client.execute("DEL", self.redis_key(key))
            else:
                deleted = await self._client.delete(self.redis_key(key))
        except REDIS_UNAVAILABLE as exc:
            _unavailable("reset", exc)
        except RespError as exc:
            _reply_error("reset", exc)
        return bool(deleted)

    async def ping(self) -> bool:
        try:
            if isinstance(self._client, _PIPELINED):
                return bool(await self._client.execute("PING") == b"PONG")
            return bool(await self._client.ping())
        except Exception:
            return False

    async def close(self) -> None:
        if self._owns_client:
            if isinstance(self._client, _PIPELINED):
                await self._client.close()
            else:
                await self._client.aclose()

    async def _write(
        self, script: str, key: str, args: tuple[Any, ...], *, wrote: Callable[[Any], bool]
    ) -> Any:
        """Run a writing script; with ``wait_replicas``, WAIT for the replicas when ``wrote(reply)`` says it
        wrote (a replay or a refusal writes nothing, so it has nothing to wait for)."""
        if not self._wait_replicas:
            return await self._run(script, key, args)
        try:
            reply, acked = await self._run_and_wait(script, key, args)
        except REDIS_UNAVAILABLE as exc:
            _unavailable(script, exc)
        if wrote(reply) and (acked is None or acked < self._wait_replicas):
            raise NotReady(
                f"redis window store: {script} not acknowledged by {self._wait_replicas} replica(s) within "
                f"{self._wait_ms} ms ({'the node changed' if acked is None else f'{acked} did'}); it may be lost "
                "in a failover"
            )
        return reply

    async def _run_and_wait(self, script: str, key: str, args: tuple[Any, ...]) -> tuple[Any, int | None]:
        """EVALSHA then WAIT on one connection (a pipeline: one round trip, in order), loading the script
        once on NOSCRIPT. Returns the script's reply and how many replicas acknowledged it (None when a
        cluster's slot moved meanwhile: the WAIT may have run on another node than the write)."""
        assert not isinstance(self._client, _PIPELINED)
        source = self._scripts[script]
        client = self._client
        for attempt in range(2):
            pipe: Any = client.pipeline(transaction=False)
            pipe.execute_command("EVALSHA", source.sha, 1, key, *args)
            node: str | None = None
            if isinstance(client, RedisCluster):
                await client.initialize()  # the slot map (a no-op once loaded)
                master = client.get_node_from_key(key)  # WAIT must run on the connection of the slot's master
                if master is None:
                    raise rx.SlotNotCoveredError(f"no master for the slot of {key!r}")
                node = master.name
                pipe.execute_command("WAIT", self._wait_replicas, self._wait_ms, target_nodes=master)
            else:
                pipe.execute_command("WAIT", self._wait_replicas, self._wait_ms)
            reply, acked = await pipe.execute(raise_on_error=False)
            if isinstance(reply, NoScriptError) and attempt == 0:
                await self._client.script_load(source.source)  # a cluster loads it on every master
                continue
            if isinstance(reply, BaseException):
                raise reply
            if isinstance(acked, ResponseError):
                return reply, None  # e.g. the node became a replica: nothing says the write is replicated
            if isinstance(acked, BaseException):
                raise acked
            if (
                isinstance(client, RedisCluster)
                and getattr(client.get_node_from_key(key), "name", None) != node
            ):
                return reply, None
            return reply, int(acked)
        raise AssertionError("unreachable")

    async def _run(self, script: str, key: str, args: tuple[Any, ...]) -> Any:
        """Run one of the store's Lua scripts on ``key``: EVALSHA, and on NOSCRIPT load it and retry once."""
        try:
            if not isinstance(self._client, _PIPELINED):
                return await self._registered[script](keys=[key], args=args)
            return await self._client.run_script(self._scripts[script], [key], args)
        except REDIS_UNAVAILABLE as exc:
            _unavailable(script, exc)
        except RespError as exc:
            _reply_error(script, exc)


_PIPELINED = (PipelinedRedis, PipelinedCluster)


def pipelined_client(
    topology: RedisTopology, *, timeout_s: float, connect_timeout_s: float | None = None
) -> PipelinedRedis | PipelinedCluster | None:
    """The pipelined client for a standalone server or a Cluster at a plain ``redis://`` URL; None where
    redis-py serves (TLS, query options, Sentinel)."""
    if topology.mode == "standalone":
        return PipelinedRedis.from_url(topology.url, timeout_s=timeout_s, connect_timeout_s=connect_timeout_s)
    if topology.mode == "cluster":
        seeds = [parse_address(n, DEFAULT_PORT, "cluster node") for n in topology.cluster_nodes]
        return PipelinedCluster.from_url(
            topology.url, seeds, timeout_s=timeout_s, connect_timeout_s=connect_timeout_s
        )
    return None


def _unavailable(op: str, exc: BaseException) -> NoReturn:
    raise NotReady(f"redis window store unavailable ({op}): {type(exc).__name__}: {exc}") from exc


def _reply_error(op: str, exc: RespError) -> NoReturn:
    if exc.code in _UNAVAILABLE_REPLIES:
        _unavailable(op, exc)
    raise exc  # a script or type error: a bug, not an outage


# A packed step (one sorted-set member):
#   version:u8 | seq:u64 | len(digest):u16 | digest | len(decision):u32 | decision | record
# The seq makes members unique even for identical payloads. The header (up to and including the digest) is
# what "same seq, same digest" compares, as a prefix, so the script never parses a step.
_FORMAT_VERSION = 1
_HEAD = struct.Struct(">BQH")
_DECISION_LEN = struct.Struct(">I")


def _head(seq: int, digest: str) -> bytes:
    raw = digest.encode()
    return _HEAD.pack(_FORMAT_VERSION, seq, len(raw)) + raw


def _pack(step: StoredStep) -> tuple[bytes, int]:
    head = _head(step.seq, step.digest)
    return b"".join((head, _DECISION_LEN.pack(len(step.decision)), step.decision, step.record)), len(head)


def _unpack(packed: bytes) -> StoredStep:
    version, seq, digest_len = _HEAD.unpack_from(packed)
    if version != _FORMAT_VERSION:
        raise ValueError(f"unknown window step format version {version}")
    pos = _HEAD.size
    digest = packed[pos : pos + digest_len].decode()
    pos += digest_len
    (decision_len,) = _DECISION_LEN.unpack_from(packed, pos)
    pos += _DECISION_LEN.size
    decision = packed[pos : pos + decision_len]
    if len(decision) != decision_len:
        raise ValueError("truncated window step")
    return StoredStep(seq=seq, digest=digest, record=packed[pos + decision_len :], decision=decision)
