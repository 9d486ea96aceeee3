"""In-process window store: for embedded mode, tests and single-replica deployments."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

from services.core.errors import InvalidInput
from services.logic.store.base import (
    AppendResult,
    AppendStatus,
    SessionKey,
    StoredStep,
    WindowStore,
    check_append_args,
)

# Expired sessions removed per append by the sweep: keeps each append O(1) while idle sessions still drain.
_SWEEP_BATCH = 16


@dataclass(slots=True)
class _Window:
    steps: list[StoredStep]
    expires_at: float


class MemoryWindowStore(WindowStore):
    """Window store in a dict, bounded by TTL expiry and by ``max_sessions``.

    Expired sessions are dropped lazily on access and by a cheap sweep on each append (the least recently
    appended sessions first). When ``max_sessions`` is reached, a new session evicts the least recently
    appended one, as a Redis ``maxmemory`` policy would: that session loses its history, never the service.
    """

    def __init__(self, *, max_sessions: int = 100_000, clock: Callable[[], float] = time.monotonic) -> None:
        if max_sessions < 1:
            raise InvalidInput(f"max_sessions must be positive, got {max_sessions}")
        self._max_sessions = max_sessions
        self._clock = clock
        # Ordered by last append, oldest first: the order both the sweep and the eviction want.
        self._windows: OrderedDict[SessionKey, _Window] = OrderedDict()
        # Every critical section below is synchronous (no await), so it is atomic on one event loop; the
        # lock also makes it so across threads and loops. It is never held across an await, so it cannot
        # block the loop for longer than a dict operation.
        self._lock = threading.Lock()

    def __len__(self) -> int:
        """Number of sessions held, expired ones not yet swept included."""
        return len(self._windows)

    async def read(self, key: SessionKey) -> list[StoredStep]:
        with self._lock:
            window = self._live(key, self._clock())
            return list(window.steps) if window else []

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
        with self._lock:
            now = self._clock()
            self._sweep(now)
            window = self._live(key, now)
            steps = window.steps if window else []
            last_seq = steps[-1].seq if steps else None
            for stored in steps:
                if stored.seq == step.seq:
                    same = stored.digest == step.digest
                    status = AppendStatus.DUPLICATE if same else AppendStatus.SEQ_CONFLICT
                    return AppendResult(status, stored, last_seq)
            # The newest step is never trimmed, so the window's last seq is the last seq ever accepted.
            if last_seq is not None and step.seq <= last_seq:
                return AppendResult(AppendStatus.STALE, None, last_seq)
            if expected_last_seq != last_seq or (
                expected_last_digest is not None and steps and steps[-1].digest != expected_last_digest
            ):
                return AppendResult(AppendStatus.RACED, None, last_seq)
            if window is None:
                while len(self._windows) >= self._max_sessions:
                    self._windows.popitem(last=False)
                window = self._windows[key] = _Window([], 0.0)
            window.steps.append(step)
            del window.steps[:-max_len]
            window.expires_at = now + ttl_s
            self._windows.move_to_end(key)
            return AppendResult(AppendStatus.APPENDED, None, step.seq)

    async def replace(self, key: SessionKey, previous: StoredStep, new: StoredStep) -> bool:
        if new.seq != previous.seq:
            raise InvalidInput("a replacement keeps the seq of the step it replaces")
        with self._lock:
            window = self._live(key, self._clock())
            if window is None:
                return False
            for i, stored in enumerate(window.steps):
                if stored == previous:
                    window.steps[i] = new
                    return True
            return False

    async def reset(self, key: SessionKey) -> bool:
        with self._lock:
            window = self._windows.pop(key, None)
            return window is not None and window.expires_at > self._clock()

    async def ping(self) -> bool:
        return True

    async def close(self) -> None:
        with self._lock:
            self._windows.clear()

    def _live(self, key: SessionKey, now: float) -> _Window | None:
        window = self._windows.get(key)
        if window is not None and window.expires_at <= now:
            del self._windows[key]
            return None
        return window

    def _sweep(self, now: float) -> None:
        # Stops at the first live session: with per-call TTLs the order is only approximately by expiry,
        # and lazy expiry plus max_sessions bound whatever this misses.
        for _ in range(_SWEEP_BATCH):
            oldest = next(iter(self._windows.values()), None)
            if oldest is None or oldest.expires_at > now:
                return
            self._windows.popitem(last=False)
