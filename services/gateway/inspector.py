"""The decision inspector's core: records each decision after it is made, and fans new ones out to live
subscribers (the UI's event stream).

Recording never fails a check and never holds it up: an in-memory history is updated inline (a deque append);
a Redis history is written by one background task from a bounded queue, in order. A record that cannot be
written (queue full, store down, a bug) is logged and counted in ``guardad_inspector_failures_total{reason}``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager, suppress
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from services.core.domain import Step
from services.gateway.history import (
    DecisionHistory,
    FrameOverlay,
    HistoryEntry,
    HistoryLimits,
    HistoryRecord,
    MemoryDecisionHistory,
    RedisDecisionHistory,
    StepSummary,
    StoredFrame,
    media_type_of,
)
from services.gateway.metrics import GatewayMetrics
from services.gateway.schema import CheckResponse
from services.gateway.settings import GatewaySettings
from services.logic.settings import LogicSettings
from services.logic.store.base import SessionKey
from services.logic.store.topology import RedisTopology

if TYPE_CHECKING:  # perception loads only where it is configured (services.gateway.app)
    from services.perception import PerceptionResult

log = logging.getLogger("guardad.inspector")

_BATCH = 256  # queued records written per round trip (in order)


@dataclass(slots=True, eq=False)
class Subscriber:
    """One live viewer of a session: a bounded queue; when it overflows the oldest entries are dropped and
    ``lagged`` tells the viewer to re-read the history."""

    queue: asyncio.Queue[HistoryEntry]
    lagged: bool = False

    async def next(self, timeout_s: float) -> HistoryEntry | None:
        """The next entry, or None after ``timeout_s`` without one."""
        try:
            return await asyncio.wait_for(self.queue.get(), timeout_s)
        except TimeoutError:
            return None

    def offer(self, entry: HistoryEntry) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.lagged = True
        self.queue.put_nowait(entry)


@dataclass(slots=True)
class _Hub:
    subscribers: dict[SessionKey, set[Subscriber]] = field(default_factory=dict)


class Inspector:
    """Records decisions into a :class:`DecisionHistory` and streams them to subscribers."""

    def __init__(
        self,
        history: DecisionHistory,
        metrics: GatewayMetrics,
        *,
        queue_size: int = 1024,
        subscriber_queue: int = 64,
        heartbeat_s: float = 15.0,
    ) -> None:
        self.history = history
        self.metrics = metrics
        self.heartbeat_s = heartbeat_s
        self._subscriber_queue = subscriber_queue
        self._queue: asyncio.Queue[HistoryRecord] = asyncio.Queue(maxsize=queue_size)
        self._worker: asyncio.Task[None] | None = None
        self._hub = _Hub()
        self._store_delivers: bool | None = None  # known once started

    @classmethod
    def from_settings(
        cls, settings: GatewaySettings, metrics: GatewayMetrics, logic: LogicSettings | None = None
    ) -> Inspector | None:
        """The inspector the settings ask for, or None when ``history_store`` is 'off'."""
        kind = settings.history_store
        if kind == "off":
            return None
        logic = logic or LogicSettings()
        limits = HistoryLimits(
            max_decisions=settings.history_max_decisions,
            max_frames=settings.history_max_frames,
            max_frame_bytes=settings.history_max_frame_bytes,
            max_sessions=settings.history_max_sessions,
            ttl_s=settings.history_ttl_s or logic.session_ttl_s,
        )
        history: DecisionHistory
        if kind == "redis" or (kind == "auto" and logic.store == "redis"):
            # A URL of its own is a separate standalone Redis; else the logic's, whatever its topology.
            topology = RedisTopology(settings.history_redis_url) if settings.history_redis_url else None
            history = RedisDecisionHistory.from_topology(
                topology or logic.redis_topology,
                limits,
                prefix=settings.history_redis_prefix or logic.redis_prefix,
                timeout_s=settings.history_redis_timeout_s,
            )
        else:
            history = MemoryDecisionHistory(limits)
        return cls(
            history,
            metrics,
            queue_size=settings.history_queue_size,
            subscriber_queue=settings.history_subscriber_queue,
        )

    # --- recording -----------------------------------------------------------------------------------------
    async def record(
        self,
        tenant: str,
        step: Step,
        response: CheckResponse,
        *,
        frame: bytes | None,
        perception: PerceptionResult | None,
        fallback_reason: str | None,
        resubmit: bool,
    ) -> None:
        """Record one decision. Never raises: a failure is logged and counted."""
        try:
            entry = HistoryEntry(
                seq=response.seq,
                at=time.time(),
                trace_id=response.trace_id,
                resubmit=resubmit,
                frame=frame is not None,
                fallback_reason=fallback_reason,
                step=StepSummary.of(step),
                decision=response,
            )
            stored = None if frame is None else self._frame(step, response.seq, frame, perception)
            record = HistoryRecord(tenant, entry, stored)
            if self.history.background:
                self._enqueue(record)
            else:
                await self.history.record(tenant, entry, stored)
                self._publish(SessionKey(tenant, step.session_id), entry)
        except Exception as exc:  # never fail a check for the inspector
            self._failed("error", exc)

    def _frame(self, step: Step, seq: int, image: bytes, seen: PerceptionResult | None) -> StoredFrame:
        keep = len(image) <= self.history.limits.max_frame_bytes
        overlay = FrameOverlay(
            seq=seq,
            media_type=media_type_of(image),
            image_stored=keep,
            image_bytes=len(image),
            image_width=None if seen is None else seen.image_width,
            image_height=None if seen is None else seen.image_height,
            traffic_light=str(step.environment.traffic_light),
            signs=tuple(str(s) for s in step.environment.signs),
            entities=step.entities,
            traffic_lights=() if seen is None else seen.traffic_lights,
            model=None if seen is None else seen.model,
        )
        return StoredFrame(overlay, image if keep else None)

    def _enqueue(self, record: HistoryRecord) -> None:
        try:
            self._queue.put_nowait(record)
        except asyncio.QueueFull:
            self._failed("queue_full", None)
            return
        if self._worker is None or self._worker.done():
            self._worker = asyncio.create_task(self._drain(), name="inspector-recorder")

    async def _drain(self) -> None:
        while not self._queue.empty():
            batch: list[HistoryRecord] = []
            while len(batch) < _BATCH and not self._queue.empty():
                batch.append(self._queue.get_nowait())
            try:
                outcomes = await self.history.record_many(batch)
            except Exception as exc:  # a backend bug: count it, keep draining
                outcomes = [exc for _ in batch]
            for r, outcome in zip(batch, outcomes, strict=True):
                if outcome is not None:
                    self._failed("error", outcome)
                elif not self._store_delivers:
                    self._publish(SessionKey(r.tenant, r.entry.decision.session_id), r.entry)
                self._queue.task_done()

    def _failed(self, reason: str, exc: BaseException | None) -> None:
        self.metrics.inspector_failures.labels(reason).inc()
        detail = "" if exc is None else f": {type(exc).__name__}: {exc}"
        log.warning("inspector: a decision was not recorded (%s)%s", reason, detail)

    async def flush(self) -> None:
        """Wait until every queued record is written (tests, shutdown)."""
        await self._queue.join()

    # --- reading -------------------------------------------------------------------------------------------
    async def forget(self, tenant: str, session: str) -> None:
        try:
            await self.history.forget(tenant, session)
        except Exception as exc:
            log.warning("inspector: could not forget a session: %s: %s", type(exc).__name__, exc)

    # --- live ----------------------------------------------------------------------------------------------
    async def _start_events(self) -> None:
        if self._store_delivers is None:
            self._store_delivers = await self.history.start_events(self._publish)

    def _publish(self, key: SessionKey, entry: HistoryEntry) -> None:
        for sub in self._hub.subscribers.get(key, ()):
            sub.offer(entry)

    @asynccontextmanager
    async def subscribe(self, tenant: str, session: str) -> AsyncIterator[Subscriber]:
        """A live subscription to a session's new decisions; removed when the block exits (disconnect)."""
        await self._start_events()
        key = SessionKey(tenant, session)
        sub = Subscriber(asyncio.Queue(maxsize=self._subscriber_queue))
        subs = self._hub.subscribers.setdefault(key, set())
        first = not subs
        subs.add(sub)
        try:
            if first and self._store_delivers:
                await self.history.watch(key)
            yield sub
        finally:
            subs.discard(sub)
            if not subs:
                self._hub.subscribers.pop(key, None)
                if self._store_delivers:
                    with suppress(Exception):
                        await self.history.unwatch(key)

    def subscriber_count(self, tenant: str | None = None, session: str | None = None) -> int:
        if tenant is not None and session is not None:
            return len(self._hub.subscribers.get(SessionKey(tenant, session), ()))
        return sum(len(s) for s in self._hub.subscribers.values())

    async def close(self) -> None:
        if self._worker is not None and not self._worker.done():
            try:
                await asyncio.wait_for(self.flush(), 2.0)
            except TimeoutError:
                self._worker.cancel()
                with suppress(asyncio.CancelledError):
                    await self._worker
        await self.history.close()
