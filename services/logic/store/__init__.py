"""Per-session window store of the logic service: the newest steps of each session, appended atomically.

:class:`WindowStore` is the interface; :class:`MemoryWindowStore` and :class:`RedisWindowStore` implement it.
Steps are opaque to the store (:class:`StoredStep`); :meth:`WindowStore.append` reports an
:class:`AppendResult` whose :class:`AppendStatus` says whether the step was appended or why not.
"""

from services.logic.store.base import (
    AppendResult,
    AppendStatus,
    SessionKey,
    StoredStep,
    WindowStore,
)
from services.logic.store.memory import MemoryWindowStore
from services.logic.store.redis import RedisWindowStore

__all__ = [
    "AppendResult",
    "AppendStatus",
    "MemoryWindowStore",
    "RedisWindowStore",
    "SessionKey",
    "StoredStep",
    "WindowStore",
]
