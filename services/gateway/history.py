"""Recent decisions per session, for the decision inspector: a small async store, in memory or in Redis.

Everything is bounded. Per session: the newest ``max_decisions`` decisions, the newest ``max_frames`` frames
(each at most ``max_frame_bytes``; a larger frame keeps its overlay, not its image) and a summary of counts;
every write refreshes the session's TTL, so its history expires with it. Per tenant: an index of the
``max_sessions`` most recently active sessions (a session pushed out of it is forgotten).

Redis layout (the same hash tag as the logic's window, so one session lives on one Cluster slot)::

    {prefix}{tenant:session}:inspector:decisions   list of HistoryEntry JSON, oldest first
    {prefix}{tenant:session}:inspector:frames      sorted set of packed frames scored by seq
    {prefix}{tenant:session}:inspector:summary     hash of counts
    {prefix}{tenant:session}:inspector:events      pub/sub channel: each recorded entry, as JSON
    {prefix}{tenant}:inspector:sessions            sorted set of session ids scored by last write (unix s)

One Lua script writes a session's three keys and publishes the entry (atomic, one round trip); a second call
updates the tenant's index (another slot in a Cluster). On a Cluster the events channel is a classic pub/sub
channel, which every node forwards to its subscribers, so a watcher may listen on any node.
"""

from __future__ import annotations

import asyncio
import json
import logging
import struct
import threading
import time
from abc import ABC, abstractmethod
from collections import OrderedDict, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, NoReturn

from pydantic import BaseModel, ConfigDict, Field
from redis.asyncio.client import PubSub
from redis.exceptions import NoScriptError

from services.core.domain import Decision, Entity, Step
from services.core.errors import InvalidInput, NotReady
from services.logic.store.base import SessionKey
from services.logic.store.redis import REDIS_UNAVAILABLE, pipelined_client
from services.logic.store.resp import LuaScript, PipelinedRedis, ScriptCall
from services.logic.store.resp_cluster import PipelinedCluster
from services.logic.store.topology import RedisClient, RedisTopology, connect_redis
from services.perception.scene import ObservedLight

log = logging.getLogger("guardad.inspector")

_TEXT_LIMIT = 512  # characters of the step's action text and query kept in the history


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StepSummary(_Model):
    """What the step brought, shortened: enough to read the timeline without the full step."""

    action_text: str | None = Field(default=None, description="The model's answer (first 512 characters).")
    action: str | None = Field(default=None, description="A structured action as lateral/longitudinal.")
    traffic_light: str = "none"
    signs: tuple[str, ...] = ()
    entities: int = Field(default=0, description="Entities the logic saw (from perception when it ran).")
    ego_speed: float | None = None
    query: str | None = Field(default=None, description="The model's text input (first 512 characters).")

    @classmethod
    def of(cls, step: Step) -> StepSummary:
        a = step.action
        structured = f"{a.lateral}/{a.longitudinal}" if a.lateral and a.longitudinal else None
        return cls(
            action_text=None if a.text is None else a.text[:_TEXT_LIMIT],
            action=structured,
            traffic_light=str(step.environment.traffic_light),
            signs=tuple(str(s) for s in step.environment.signs),
            entities=len(step.entities),
            ego_speed=step.ego.speed,
            query=None if step.query is None else step.query[:_TEXT_LIMIT],
        )


class HistoryEntry(_Model):
    """One recorded decision: the decision as returned, what the step brought, and how it came about."""

    seq: int
    at: float = Field(description="When the decision was made (unix seconds).")
    trace_id: str
    resubmit: bool = Field(default=False, description="The caller's own revised answer for an answered seq.")
    frame: bool = Field(default=False, description="The step carried a frame (see .../frames/{seq}).")
    fallback_reason: str | None = Field(
        default=None, description="Why the safe fallback was used, if it was."
    )
    step: StepSummary
    decision: Decision


def record_json(entry: HistoryEntry) -> str:
    """The entry as stored, what ``model_dump_json(by_alias=True)`` writes, reusing the decision's encoding
    when its response has one already (a REST body's; the decision is the last field). Otherwise one pass
    encodes it all: two passes and a join would cost more than they share."""
    encoded = getattr(entry.decision, "encoded_decision", None)
    shared = encoded() if encoded is not None else None
    if shared is None:
        return entry.model_dump_json(by_alias=True)
    head = entry.model_dump_json(by_alias=True, exclude=_DECISION)
    return f'{head[:-1]},"decision":{shared.decode()}}}'


_DECISION = {"decision"}


class FrameOverlay(_Model):
    """What is drawn over a stored frame: the boxes (frame pixels), classes, regions and light colours."""

    seq: int
    media_type: str = Field(description="image/jpeg or image/png")
    image_stored: bool = Field(description="False when the frame was over the byte cap (overlay only).")
    image_bytes: int = Field(description="Size of the frame as sent.")
    image_width: int | None = None
    image_height: int | None = None
    traffic_light: str = Field(default="none", description="The governing light the logic used.")
    signs: tuple[str, ...] = ()
    entities: tuple[Entity, ...] = ()
    traffic_lights: tuple[ObservedLight, ...] = ()
    model: str | None = Field(default=None, description="The detector; None when the step brought entities.")


@dataclass(frozen=True, slots=True)
class StoredFrame:
    overlay: FrameOverlay
    image: bytes | None  # None: over the byte cap


class SessionSummary(_Model):
    """A session in the inspector's index, with counts over every decision recorded for it."""

    session_id: str
    steps: int = 0
    violations: int = 0
    revisions: int = 0
    fallbacks: int = 0
    degraded: int = 0
    last_seq: int | None = None
    first_at: float | None = None
    last_at: float | None = None


def media_type_of(image: bytes) -> str:
    if image.startswith(b"\x89PNG"):
        return "image/png"
    return "image/jpeg"


@dataclass(frozen=True, slots=True)
class HistoryLimits:
    max_decisions: int = 200
    max_frames: int = 5
    max_frame_bytes: int = 2 * 1024 * 1024
    max_sessions: int = 1000
    ttl_s: float = 600.0

    def __post_init__(self) -> None:
        for name in ("max_decisions", "max_frames", "max_frame_bytes", "max_sessions"):
            if getattr(self, name) < 1:
                raise InvalidInput(f"{name} must be positive")
        if not self.ttl_s >= 0.001:
            raise InvalidInput("ttl_s must be at least 0.001 s")


Deliver = Callable[[SessionKey, HistoryEntry], None]


@dataclass(frozen=True, slots=True)
class HistoryRecord:
    """One decision to record: its tenant, the entry, and its frame (if the step brought one)."""

    tenant: str
    entry: HistoryEntry
    frame: StoredFrame | None


class DecisionHistory(ABC):
    """Recent decisions, frames and per-tenant session index. Backend failures raise NotReady.

    ``background``: whether :meth:`record` does I/O (the inspector then records from a background queue,
    off the check path) or is a cheap in-memory update (done inline, after the decision is made)."""

    background: bool = False

    def __init__(self, limits: HistoryLimits) -> None:
        self.limits = limits

    @abstractmethod
    async def record(self, tenant: str, entry: HistoryEntry, frame: StoredFrame | None) -> None:
        """Append ``entry`` (and its frame) to its session, trim, refresh the TTL, update the index."""

    async def record_many(self, records: Sequence[HistoryRecord]) -> list[Exception | None]:
        """Record several entries in order; one outcome per record (None, or the error it got).

        A backend that does I/O overrides this to write them in one round trip."""
        outcomes: list[Exception | None] = []
        for r in records:
            try:
                await self.record(r.tenant, r.entry, r.frame)
            except Exception as exc:
                outcomes.append(exc)
            else:
                outcomes.append(None)
        return outcomes

    @abstractmethod
    async def decisions(self, tenant: str, session: str, limit: int) -> list[HistoryEntry]:
        """The newest ``limit`` decisions of the session, oldest first."""

    @abstractmethod
    async def frame(self, tenant: str, session: str, seq: int) -> StoredFrame | None:
        """The stored frame of step ``seq``, if it is still kept."""

    @abstractmethod
    async def sessions(self, tenant: str, limit: int) -> list[SessionSummary]:
        """The tenant's most recently active sessions, newest first."""

    @abstractmethod
    async def forget(self, tenant: str, session: str) -> None:
        """Drop the session's history (a session reset)."""

    async def start_events(self, deliver: Deliver) -> bool:
        """Have the store deliver every recorded entry (of any replica) to ``deliver``, for watched sessions.
        False when the store cannot (then the caller delivers its own records)."""
        return False

    async def watch(self, key: SessionKey) -> None:  # noqa: B027 - optional hook
        """Start delivering ``key``'s entries (see :meth:`start_events`)."""

    async def unwatch(self, key: SessionKey) -> None:  # noqa: B027 - optional hook
        """Stop delivering ``key``'s entries."""

    async def ping(self) -> bool:
        return True

    async def close(self) -> None:
        return None


# --- memory ----------------------------------------------------------------------------------------------
@dataclass(slots=True)
class _Session:
    decisions: deque[HistoryEntry]
    frames: OrderedDict[int, StoredFrame] = field(default_factory=OrderedDict)
    summary: dict[str, Any] = field(default_factory=dict)
    expires_at: float = 0.0


class MemoryDecisionHistory(DecisionHistory):
    """In-process history (embedded mode, one replica). Bounded by the limits, per tenant."""

    def __init__(self, limits: HistoryLimits | None = None, *, clock: Callable[[], float] = time.monotonic):
        super().__init__(limits or HistoryLimits())
        self._clock = clock
        # tenant -> session id -> state, ordered by last write (oldest first)
        self._tenants: dict[str, OrderedDict[str, _Session]] = {}
        self._lock = threading.Lock()  # never held across an await

    def _live(self, tenant: str, session: str, now: float) -> _Session | None:
        sessions = self._tenants.get(tenant)
        state = None if sessions is None else sessions.get(session)
        if state is not None and state.expires_at <= now:
            assert sessions is not None
            del sessions[session]
            return None
        return state

    async def record(self, tenant: str, entry: HistoryEntry, frame: StoredFrame | None) -> None:
        SessionKey(tenant, entry.decision.session_id)  # validates the ids
        limits, now = self.limits, self._clock()
        session = entry.decision.session_id
        with self._lock:
            sessions = self._tenants.setdefault(tenant, OrderedDict())
            state = self._live(tenant, session, now)
            if state is None:
                state = _Session(deque(maxlen=limits.max_decisions))
                sessions[session] = state
            sessions.move_to_end(session)
            state.decisions.append(entry)
            state.expires_at = now + limits.ttl_s
            _count(state.summary, entry)
            if frame is not None:
                state.frames.pop(entry.seq, None)
                state.frames[entry.seq] = frame
                while len(state.frames) > limits.max_frames:
                    state.frames.popitem(last=False)
            while len(sessions) > limits.max_sessions:
                sessions.popitem(last=False)
            # Expired sessions at the old end, a few per write.
            for _ in range(4):
                oldest = next(iter(sessions.values()))
                if oldest.expires_at > now:
                    break
                sessions.popitem(last=False)

    async def decisions(self, tenant: str, session: str, limit: int) -> list[HistoryEntry]:
        with self._lock:
            state = self._live(tenant, session, self._clock())
            return [] if state is None else list(state.decisions)[-limit:]

    async def frame(self, tenant: str, session: str, seq: int) -> StoredFrame | None:
        with self._lock:
            state = self._live(tenant, session, self._clock())
            return None if state is None else state.frames.get(seq)

    async def sessions(self, tenant: str, limit: int) -> list[SessionSummary]:
        now = self._clock()
        with self._lock:
            sessions = self._tenants.get(tenant, OrderedDict())
            live = [(sid, s) for sid, s in reversed(sessions.items()) if s.expires_at > now][:limit]
            return [SessionSummary(session_id=sid, **s.summary) for sid, s in live]

    async def forget(self, tenant: str, session: str) -> None:
        with self._lock:
            self._tenants.get(tenant, OrderedDict()).pop(session, None)

    async def close(self) -> None:
        with self._lock:
            self._tenants.clear()


def _count(summary: dict[str, Any], entry: HistoryEntry) -> None:
    d = entry.decision
    for name, add in (
        ("steps", 1),
        ("violations", int(d.violation)),
        ("revisions", int(d.revised)),
        ("fallbacks", int(entry.fallback_reason is not None)),
        ("degraded", int(d.degraded)),
    ):
        summary[name] = summary.get(name, 0) + add
    summary["last_seq"] = entry.seq
    summary["last_at"] = entry.at
    summary.setdefault("first_at", entry.at)


# --- redis -----------------------------------------------------------------------------------------------
_UNAVAILABLE = REDIS_UNAVAILABLE  # the same outage errors as the window store's

# KEYS: decisions, frames, summary. ARGV: entry JSON, max_decisions, ttl ms, seq, packed frame ('' = none),
# max_frames, violation, revised, fallback, degraded, at, channel.
_RECORD_LUA = """
local ttl = ARGV[3]
redis.call('RPUSH', KEYS[1], ARGV[1])
redis.call('LTRIM', KEYS[1], -tonumber(ARGV[2]), -1)
redis.call('PEXPIRE', KEYS[1], ttl)
if ARGV[5] ~= '' then
  redis.call('ZREMRANGEBYSCORE', KEYS[2], ARGV[4], ARGV[4])
  redis.call('ZADD', KEYS[2], ARGV[4], ARGV[5])
  local size = redis.call('ZCARD', KEYS[2])
  local keep = tonumber(ARGV[6])
  if size > keep then redis.call('ZREMRANGEBYRANK', KEYS[2], 0, size - keep - 1) end
end
if redis.call('EXISTS', KEYS[2]) == 1 then redis.call('PEXPIRE', KEYS[2], ttl) end
redis.call('HINCRBY', KEYS[3], 'steps', 1)
redis.call('HINCRBY', KEYS[3], 'violations', ARGV[7])
redis.call('HINCRBY', KEYS[3], 'revisions', ARGV[8])
redis.call('HINCRBY', KEYS[3], 'fallbacks', ARGV[9])
redis.call('HINCRBY', KEYS[3], 'degraded', ARGV[10])
redis.call('HSET', KEYS[3], 'last_seq', ARGV[4], 'last_at', ARGV[11])
redis.call('HSETNX', KEYS[3], 'first_at', ARGV[11])
redis.call('PEXPIRE', KEYS[3], ttl)
redis.call('PUBLISH', ARGV[12], ARGV[1])
return 1
"""

# KEYS: the tenant's index. ARGV: now (unix s), ttl s, max sessions, then the session ids written (all at
# once, so a batch never pushes out a session it just wrote unless it wrote more than the cap). Returns the
# sessions pushed out of the index (their history is then deleted by the caller).
_INDEX_LUA = """
local now = tonumber(ARGV[1])
for i = 4, #ARGV do
  redis.call('ZADD', KEYS[1], now, ARGV[i])
end
redis.call('ZREMRANGEBYSCORE', KEYS[1], '-inf', '(' .. (now - tonumber(ARGV[2])))
local size = redis.call('ZCARD', KEYS[1])
local keep = tonumber(ARGV[3])
local evicted = {}
if size > keep then
  evicted = redis.call('ZRANGE', KEYS[1], 0, size - keep - 1)
  redis.call('ZREMRANGEBYRANK', KEYS[1], 0, size - keep - 1)
end
redis.call('PEXPIRE', KEYS[1], math.floor(tonumber(ARGV[2]) * 1000))
return evicted
"""


_RECORD, _INDEX = LuaScript(_RECORD_LUA), LuaScript(_INDEX_LUA)

# A packed frame: len(overlay JSON):u32 | overlay JSON | image (possibly empty)
_OVERLAY_LEN = struct.Struct(">I")
_PUBSUB_POLL_S = 1.0


class RedisDecisionHistory(DecisionHistory):
    """History in Redis, shared by every gateway replica; live entries travel over pub/sub."""

    background = True

    def __init__(
        self,
        client: RedisClient,
        limits: HistoryLimits | None = None,
        *,
        prefix: str = "guardad:",
        fast: PipelinedRedis | PipelinedCluster | None = None,
    ) -> None:
        super().__init__(limits or HistoryLimits())
        if "{" in prefix or "}" in prefix:
            raise InvalidInput(f"key prefix must not contain braces (they delimit the hash tag): {prefix!r}")
        self._client = client
        self._prefix = prefix
        self._registered = {s.source: client.register_script(s.source) for s in (_RECORD, _INDEX)}
        # The record path's own pipelined connection (plain redis:// URLs); reads and pub/sub use redis-py.
        self._fast = fast
        self._pubsub: PubSub | None = None
        self._reader: asyncio.Task[None] | None = None
        self._deliver: Deliver | None = None
        self._channels: dict[str, SessionKey] = {}

    @classmethod
    def from_url(
        cls,
        url: str,
        limits: HistoryLimits | None = None,
        *,
        prefix: str = "guardad:",
        timeout_s: float = 0.5,
    ) -> RedisDecisionHistory:
        """A history on the standalone Redis at ``url``; see :meth:`from_topology`."""
        return cls.from_topology(RedisTopology(url), limits, prefix=prefix, timeout_s=timeout_s)

    @classmethod
    def from_topology(
        cls,
        topology: RedisTopology,
        limits: HistoryLimits | None = None,
        *,
        prefix: str = "guardad:",
        timeout_s: float = 0.5,
    ) -> RedisDecisionHistory:
        """A history with its own connections, each call bounded by ``timeout_s``, never retried."""
        client = connect_redis(topology, timeout_s=timeout_s, max_connections=32)
        fast = pipelined_client(topology, timeout_s=timeout_s)
        return cls(client, limits, prefix=prefix, fast=fast)

    def key(self, tenant: str, session: str, part: str) -> str:
        return f"{self._prefix}{SessionKey(tenant, session).hash_tag}:inspector:{part}"

    def _index_key(self, tenant: str) -> str:
        tag = SessionKey(tenant, "-").hash_tag.rsplit(":", 1)[0]  # '{tenant' with the tenant escaped
        return f"{self._prefix}{tag}}}:inspector:sessions"

    async def record(self, tenant: str, entry: HistoryEntry, frame: StoredFrame | None) -> None:
        (outcome,) = await self.record_many([HistoryRecord(tenant, entry, frame)])
        if outcome is not None:
            raise outcome

    async def record_many(self, records: Sequence[HistoryRecord]) -> list[Exception | None]:
        """All records in one pipelined round trip (in order), then one index update per session."""
        if not records:
            return []
        limits = self.limits
        ttl_ms = max(1, round(limits.ttl_s * 1000))
        commands: list[ScriptCall] = []
        touched: dict[str, dict[str, None]] = {}  # tenant -> sessions written, in order
        for r in records:
            entry, d = r.entry, r.entry.decision
            session = d.session_id
            touched.setdefault(r.tenant, {})[session] = None
            packed = b""
            if r.frame is not None:
                overlay = r.frame.overlay.model_dump_json(by_alias=True).encode()
                packed = _OVERLAY_LEN.pack(len(overlay)) + overlay + (r.frame.image or b"")
            keys = [self.key(r.tenant, session, p) for p in ("decisions", "frames", "summary")]
            args: list[Any] = [
                record_json(entry),
                limits.max_decisions,
                ttl_ms,
                entry.seq,
                packed,
                limits.max_frames,
                int(d.violation),
                int(d.revised),
                int(entry.fallback_reason is not None),
                int(d.degraded),
                repr(entry.at),
                self.key(r.tenant, session, "events"),
            ]
            commands.append((_RECORD, keys, args))
        now = repr(time.time())
        for tenant, sessions in touched.items():
            commands.append(
                (_INDEX, [self._index_key(tenant)], [now, limits.ttl_s, limits.max_sessions, *sessions])
            )
        try:
            replies = await self._run_scripts(commands)
        except _UNAVAILABLE as exc:
            error = NotReady(f"inspector history unavailable (record): {type(exc).__name__}: {exc}")
            return [error for _ in records]
        outcomes: list[Exception | None] = [
            reply if isinstance(reply, Exception) else None for reply in replies[: len(records)]
        ]
        for tenant, evicted in zip(touched, replies[len(records) :], strict=True):
            if isinstance(evicted, Exception):
                continue  # the index is refreshed by the session's next record
            for old in evicted:
                try:
                    await self.forget(tenant, old.decode())
                except NotReady:
                    break
        return outcomes

    async def _run_scripts(self, commands: list[ScriptCall]) -> list[Any]:
        """Each script call in one round trip; an error reply comes back in its call's place."""
        if self._fast is not None:
            return await self._fast.run_scripts(commands)
        replies = await self._pipeline(commands)
        # A cluster pipeline does not load scripts as a plain one does: a node that never ran one (or
        # restarted, or was promoted) answers NOSCRIPT, which means it ran nothing, so load and run those again.
        missing = [i for i, reply in enumerate(replies) if isinstance(reply, NoScriptError)]
        if missing:
            for source in {commands[i][0].source for i in missing}:
                await self._client.script_load(source)
            for i, reply in zip(missing, await self._pipeline([commands[i] for i in missing]), strict=True):
                replies[i] = reply
        return replies

    async def _pipeline(self, commands: list[ScriptCall]) -> list[Any]:
        pipe: Any = self._client.pipeline(transaction=False)  # a Pipeline or a ClusterPipeline
        for script, keys, args in commands:
            # With a pipeline as the client this only queues EVALSHA (a plain pipeline loads scripts on execute).
            await self._registered[script.source](keys=[str(k) for k in keys], args=args, client=pipe)
        replies: list[Any] = await pipe.execute(raise_on_error=False)
        return replies

    async def decisions(self, tenant: str, session: str, limit: int) -> list[HistoryEntry]:
        try:
            raw: Any = await self._client.lrange(self.key(tenant, session, "decisions"), -limit, -1)
        except _UNAVAILABLE as exc:
            _unavailable("decisions", exc)
        return [HistoryEntry.model_validate_json(r) for r in raw]

    async def frame(self, tenant: str, session: str, seq: int) -> StoredFrame | None:
        try:
            found: Any = await self._client.zrangebyscore(self.key(tenant, session, "frames"), seq, seq)
        except _UNAVAILABLE as exc:
            _unavailable("frame", exc)
        if not found:
            return None
        packed = found[-1]
        (n,) = _OVERLAY_LEN.unpack_from(packed)
        start = _OVERLAY_LEN.size
        overlay = FrameOverlay.model_validate_json(packed[start : start + n])
        image = packed[start + n :]
        return StoredFrame(overlay, image if overlay.image_stored else None)

    async def sessions(self, tenant: str, limit: int) -> list[SessionSummary]:
        index = self._index_key(tenant)
        try:
            ids: Any = await self._client.zrevrange(index, 0, limit - 1)
            pipe = self._client.pipeline(transaction=False)
            for sid in ids:
                pipe.hgetall(self.key(tenant, sid.decode(), "summary"))
            rows: list[dict[bytes, bytes]] = await pipe.execute() if ids else []
            gone = [sid for sid, row in zip(ids, rows, strict=True) if not row]
            if gone:
                await self._client.zrem(index, *gone)
        except _UNAVAILABLE as exc:
            _unavailable("sessions", exc)
        out = []
        for sid, row in zip(ids, rows, strict=True):
            if not row:
                continue
            fields = {k.decode(): v.decode() for k, v in row.items()}
            out.append(
                SessionSummary(
                    session_id=sid.decode(),
                    **{
                        k: int(fields.get(k, 0))
                        for k in ("steps", "violations", "revisions", "fallbacks", "degraded")
                    },
                    last_seq=int(fields["last_seq"]) if "last_seq" in fields else None,
                    first_at=float(fields["first_at"]) if "first_at" in fields else None,
                    last_at=float(fields["last_at"]) if "last_at" in fields else None,
                )
            )
        return out

    async def forget(self, tenant: str, session: str) -> None:
        try:
            await self._client.delete(
                *(self.key(tenant, session, p) for p in ("decisions", "frames", "summary"))
            )
            await self._client.zrem(self._index_key(tenant), session)
        except _UNAVAILABLE as exc:
            _unavailable("forget", exc)

    # --- live entries over pub/sub ---------------------------------------------------------------------
    async def start_events(self, deliver: Deliver) -> bool:
        self._deliver = deliver
        return True

    async def watch(self, key: SessionKey) -> None:
        channel = self.key(key.tenant, key.session, "events")
        if self._pubsub is None:
            self._pubsub = self._client.pubsub(ignore_subscribe_messages=True)
        self._channels[channel] = key
        try:
            await self._pubsub.subscribe(channel)
        except _UNAVAILABLE as exc:
            self._channels.pop(channel, None)
            _unavailable("watch", exc)
        if self._reader is None or self._reader.done():
            self._reader = asyncio.create_task(self._read(self._pubsub), name="inspector-pubsub")

    async def unwatch(self, key: SessionKey) -> None:
        channel = self.key(key.tenant, key.session, "events")
        self._channels.pop(channel, None)
        if self._pubsub is not None:
            try:
                await self._pubsub.unsubscribe(channel)
            except _UNAVAILABLE as exc:
                log.warning("inspector: unsubscribe failed: %s", type(exc).__name__)

    async def _read(self, pubsub: PubSub) -> None:
        while self._channels:
            try:
                message = await pubsub.get_message(ignore_subscribe_messages=True, timeout=_PUBSUB_POLL_S)
            except _UNAVAILABLE as exc:
                log.warning("inspector: pub/sub connection lost (%s); retrying", type(exc).__name__)
                await asyncio.sleep(_PUBSUB_POLL_S)
                continue
            if not message or message.get("type") != "message":
                continue
            channel = message["channel"].decode()
            key = self._channels.get(channel)
            if key is None or self._deliver is None:
                continue
            try:
                self._deliver(key, HistoryEntry.model_validate_json(message["data"]))
            except ValueError:
                log.warning("inspector: unreadable pub/sub entry on %s", channel)

    async def ping(self) -> bool:
        try:
            return bool(await self._client.ping())
        except Exception:
            return False

    async def close(self) -> None:
        self._channels.clear()
        if self._reader is not None:
            self._reader.cancel()
            try:
                await self._reader
            except asyncio.CancelledError:
                pass
            except _UNAVAILABLE:
                pass
        if self._pubsub is not None:
            await self._pubsub.aclose()
        await self._client.aclose()
        if self._fast is not None:
            await self._fast.close()


def _unavailable(op: str, exc: BaseException) -> NoReturn:
    raise NotReady(f"inspector history unavailable ({op}): {type(exc).__name__}: {exc}") from exc


def entry_json(entry: HistoryEntry) -> str:
    """The entry as the API and the event stream send it."""
    return json.dumps(entry.model_dump(mode="json", by_alias=True), separators=(",", ":"))
