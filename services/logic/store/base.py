"""The window store contract: keys, stored steps, append results and the :class:`WindowStore` interface."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from enum import StrEnum
from types import TracebackType
from typing import ClassVar, Self

from services.core.domain import MAX_SEQ
from services.core.errors import InvalidInput

MAX_ID_LEN = 256
MAX_DIGEST_LEN = 256
# Redis keeps the seq as a sorted-set score (a double), which is exact only up to 2**53.

# Characters that would make the Redis key ambiguous: ':' separates tenant from session, '{' '}' delimit the
# Cluster hash tag, and '%' is the escape character itself (escaping it keeps the mapping one-to-one).
_KEY_ESCAPES = str.maketrans({"%": "%25", ":": "%3A", "{": "%7B", "}": "%7D"})


@dataclass(frozen=True, slots=True)
class SessionKey:
    """One session of one tenant; the unit of isolation, expiry and atomicity."""

    tenant: str
    session: str

    def __post_init__(self) -> None:
        for name, value in (("tenant", self.tenant), ("session", self.session)):
            if not isinstance(value, str) or not value:
                raise InvalidInput(f"{name} must be a non-empty string")
            if len(value) > MAX_ID_LEN:
                raise InvalidInput(f"{name} is longer than {MAX_ID_LEN} characters")

    @property
    def hash_tag(self) -> str:
        """``{tenant:session}`` with ``% : { }`` percent-escaped, so distinct keys never share a tag."""
        return f"{{{self.tenant.translate(_KEY_ESCAPES)}:{self.session.translate(_KEY_ESCAPES)}}}"


@dataclass(frozen=True, slots=True)
class StoredStep:
    """One step of a session window. ``record`` and ``decision`` are opaque to the store."""

    seq: int
    digest: str  # content hash of the step as sent: an identical retry has the same seq and digest
    record: bytes  # what the logic needs from this step later (predicates, tracks, Z_t ...)
    decision: bytes  # the decision returned for this step, returned again on an identical retry

    def __post_init__(self) -> None:
        check_seq("seq", self.seq)
        if not isinstance(self.digest, str) or not self.digest:
            raise InvalidInput("digest must be a non-empty string")
        if len(self.digest.encode()) > MAX_DIGEST_LEN:
            raise InvalidInput(f"digest is longer than {MAX_DIGEST_LEN} bytes")
        if not isinstance(self.record, bytes) or not isinstance(self.decision, bytes):
            raise InvalidInput("record and decision must be bytes")


class AppendStatus(StrEnum):
    """Outcome of :meth:`WindowStore.append`, in the order the checks are made."""

    APPENDED = "APPENDED"  # written; the window was trimmed and the session's TTL refreshed
    DUPLICATE = "DUPLICATE"  # same seq and digest already stored: an idempotent retry, nothing written
    SEQ_CONFLICT = "SEQ_CONFLICT"  # same seq already stored with another digest
    STALE = "STALE"  # seq not after the last accepted seq (also when that seq was trimmed away)
    RACED = "RACED"  # the expected last step is outdated: re-read the window, recompute, retry


@dataclass(frozen=True, slots=True)
class AppendResult:
    status: AppendStatus
    existing: StoredStep | None  # the stored step with this seq, for DUPLICATE and SEQ_CONFLICT
    last_seq: int | None  # the window's last seq after the call; None for an empty window


class WindowStore(ABC):
    """Per-session window of the newest steps, with atomic conditional append.

    Implementations: :class:`~services.logic.store.MemoryWindowStore` (one process) and
    :class:`~services.logic.store.RedisWindowStore` (shared by replicas). Backend failures raise
    :class:`~services.core.errors.NotReady`; bad arguments raise :class:`~services.core.errors.InvalidInput`.
    """

    dependency: ClassVar[str | None] = None
    """The external service this store depends on, as /health/deps names it; None for an in-process store."""

    @abstractmethod
    async def read(self, key: SessionKey) -> list[StoredStep]:
        """The session's window, oldest first; empty for an unknown or expired session."""

    @abstractmethod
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
        """Append ``step`` if the window's last seq is still ``expected_last_seq``, in one atomic operation.

        Checks in order: same seq stored (DUPLICATE or SEQ_CONFLICT), seq not after the last one (STALE),
        ``expected_last_seq`` differs from the window's last seq, None meaning an empty window, or
        ``expected_last_digest`` (when given) differs from the last step's digest (RACED).
        Otherwise the step is appended, the window trimmed to the newest ``max_len`` steps, and the session
        expires ``ttl_s`` seconds after this append (APPENDED).
        """

    @abstractmethod
    async def replace(self, key: SessionKey, previous: StoredStep, new: StoredStep) -> bool:
        """Compare-and-set one stored step: swap ``previous`` (exactly as read) for ``new`` (same seq).
        False when ``previous`` is no longer stored (changed or trimmed meanwhile)."""

    @abstractmethod
    async def reset(self, key: SessionKey) -> bool:
        """Forget the session; True if there was something to delete."""

    @abstractmethod
    async def ping(self) -> bool:
        """Whether the store can serve now (a dependency check: the logic answers degraded without it).
        Never raises."""

    @abstractmethod
    async def close(self) -> None:
        """Release connections and memory."""

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        await self.close()


def check_seq(name: str, value: object) -> None:
    # bool is an int subclass; True as a seq is a caller bug, not seq 1.
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_SEQ:
        raise InvalidInput(f"{name} must be an integer in [0, {MAX_SEQ}], got {value!r}")


def check_append_args(expected_last_seq: int | None, max_len: int, ttl_s: float) -> None:
    """Validate the keyword arguments of :meth:`WindowStore.append` (shared by the implementations)."""
    if expected_last_seq is not None:
        check_seq("expected_last_seq", expected_last_seq)
    if not isinstance(max_len, int) or isinstance(max_len, bool) or max_len < 1:
        raise InvalidInput(f"max_len must be a positive integer, got {max_len!r}")
    # A TTL under a millisecond would round to 0 ms in Redis (PEXPIRE 0 deletes the key at once).
    if not isinstance(ttl_s, int | float) or not ttl_s >= 0.001 or ttl_s == float("inf"):
        raise InvalidInput(f"ttl_s must be a finite number of seconds >= 0.001, got {ttl_s!r}")
