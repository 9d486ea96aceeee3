"""The behavioural contract of every window store, run against both implementations through the parametrized
``store`` fixture (conftest.py), then what is specific to :class:`MemoryWindowStore` (bounds, expiry)."""

from __future__ import annotations

import asyncio
import os
import random

import pytest

from services.core.errors import InvalidInput
from services.logic.store import (
    AppendResult,
    AppendStatus,
    MemoryWindowStore,
    SessionKey,
    StoredStep,
    WindowStore,
)

KEY = SessionKey("tenant-a", "session-1")
TTL_S = 30.0


def step(seq: int, *, digest: str | None = None, decision: bytes | None = None, tag: str = "") -> StoredStep:
    """A step whose payload is derived from its seq (and ``tag``), so a read can check it byte for byte."""
    return StoredStep(
        seq=seq,
        digest=digest or f"d{seq}{tag}",
        record=f"record {seq} {tag}".encode() + bytes(range(256)),
        decision=decision if decision is not None else f"decision {seq} {tag}".encode(),
    )


async def append_chain(store: WindowStore, key: SessionKey, seqs: list[int], *, max_len: int = 100) -> None:
    last: int | None = None
    for seq in seqs:
        result = await store.append(key, step(seq), expected_last_seq=last, max_len=max_len, ttl_s=TTL_S)
        assert result == AppendResult(AppendStatus.APPENDED, None, seq)
        last = seq


async def seqs_of(store: WindowStore, key: SessionKey) -> list[int]:
    return [s.seq for s in await store.read(key)]


# --- the contract, for both implementations -----------------------------------------------------------------


async def test_unknown_session_reads_empty(store: WindowStore) -> None:
    assert await store.read(KEY) == []
    assert await store.reset(KEY) is False
    assert await store.ping() is True


async def test_append_then_read_oldest_first(store: WindowStore) -> None:
    await append_chain(store, KEY, [0, 1, 2, 5, 9])
    assert await store.read(KEY) == [step(0), step(1), step(2), step(5), step(9)]


async def test_window_is_trimmed_to_max_len(store: WindowStore) -> None:
    await append_chain(store, KEY, list(range(1, 11)), max_len=3)
    assert await seqs_of(store, KEY) == [8, 9, 10]
    # A smaller max_len on a later append trims further; the newest step always stays.
    result = await store.append(KEY, step(11), expected_last_seq=10, max_len=1, ttl_s=TTL_S)
    assert result.status is AppendStatus.APPENDED
    assert await store.read(KEY) == [step(11)]


async def test_duplicate_returns_the_stored_decision(store: WindowStore) -> None:
    await append_chain(store, KEY, [1, 2, 3])
    # An identical retry (same seq, same digest) whose recomputed decision differs: the first one wins.
    retry = step(2, decision=b"a different decision")
    result = await store.append(KEY, retry, expected_last_seq=1, max_len=100, ttl_s=TTL_S)
    assert result == AppendResult(AppendStatus.DUPLICATE, step(2), 3)
    assert result.existing is not None and result.existing.decision == b"decision 2 "
    assert await seqs_of(store, KEY) == [1, 2, 3]


async def test_same_seq_other_digest_is_a_conflict(store: WindowStore) -> None:
    await append_chain(store, KEY, [1, 2])
    for digest in ("other", "d2-longer-digest", "d"):
        result = await store.append(
            KEY, step(2, digest=digest), expected_last_seq=2, max_len=100, ttl_s=TTL_S
        )
        assert result == AppendResult(AppendStatus.SEQ_CONFLICT, step(2), 2)
    assert await store.read(KEY) == [step(1), step(2)]


async def test_old_seq_is_stale_even_after_trimming(store: WindowStore) -> None:
    await append_chain(store, KEY, [1, 3, 5, 7, 9], max_len=2)
    assert await seqs_of(store, KEY) == [7, 9]
    # 8: inside the window's range but never sent; 5 and 1: accepted once, trimmed since (no DUPLICATE).
    for seq in (8, 5, 1, 0):
        for expected in (9, None):
            result = await store.append(KEY, step(seq), expected_last_seq=expected, max_len=2, ttl_s=TTL_S)
            assert result == AppendResult(AppendStatus.STALE, None, 9)
    assert await seqs_of(store, KEY) == [7, 9]


async def test_outdated_expected_last_seq_is_raced(store: WindowStore) -> None:
    # A new session expects None.
    result = await store.append(KEY, step(1), expected_last_seq=0, max_len=10, ttl_s=TTL_S)
    assert result == AppendResult(AppendStatus.RACED, None, None)
    await append_chain(store, KEY, [1, 2])
    for expected in (None, 1, 3):
        result = await store.append(KEY, step(4), expected_last_seq=expected, max_len=10, ttl_s=TTL_S)
        assert result == AppendResult(AppendStatus.RACED, None, 2)
    assert await seqs_of(store, KEY) == [1, 2]
    result = await store.append(KEY, step(4), expected_last_seq=2, max_len=10, ttl_s=TTL_S)
    assert result == AppendResult(AppendStatus.APPENDED, None, 4)


async def test_expected_last_digest_must_match_the_last_step(store: WindowStore) -> None:
    """The expectation can name the last step itself (seq and digest): the same last seq holding another
    step (the session was reset and rewritten meanwhile) is RACED too."""
    await append_chain(store, KEY, [1, 2])
    result = await store.append(
        KEY, step(3), expected_last_seq=2, expected_last_digest="d2other", max_len=10, ttl_s=TTL_S
    )
    assert result == AppendResult(AppendStatus.RACED, None, 2)
    assert await seqs_of(store, KEY) == [1, 2]
    result = await store.append(
        KEY, step(3), expected_last_seq=2, expected_last_digest="d2", max_len=10, ttl_s=TTL_S
    )
    assert result == AppendResult(AppendStatus.APPENDED, None, 3)
    assert await seqs_of(store, KEY) == [1, 2, 3]


async def test_reset_forgets_the_session(store: WindowStore) -> None:
    other = SessionKey(KEY.tenant, "session-2")
    await append_chain(store, KEY, [5, 6])
    await append_chain(store, other, [1])
    assert await store.reset(KEY) is True
    assert await store.read(KEY) == []
    assert await store.reset(KEY) is False
    # A reset session starts over, old seqs included; the other session is untouched.
    await append_chain(store, KEY, [0])
    assert await seqs_of(store, other) == [1]


async def test_tenants_and_sessions_are_isolated(store: WindowStore) -> None:
    keys = [
        SessionKey("tenant-a", "s"),
        SessionKey("tenant-b", "s"),  # same session id, other tenant
        SessionKey("a:b", "c"),  # would collide with the next one if ':' were not escaped
        SessionKey("a", "b:c"),
        SessionKey("t", "{s}"),  # braces would break the hash tag if not escaped
        SessionKey("t", "%7Bs%7D"),  # ... and must not collide with their escaped form
    ]
    for i, key in enumerate(keys):
        r = await store.append(key, step(i, tag=str(i)), expected_last_seq=None, max_len=5, ttl_s=TTL_S)
        assert r.status is AppendStatus.APPENDED
    for i, key in enumerate(keys):
        assert await store.read(key) == [step(i, tag=str(i))]
    assert await store.reset(keys[0]) is True
    assert await store.read(keys[1]) == [step(1, tag="1")]


async def test_idle_session_expires_after_ttl(store: WindowStore) -> None:
    result = await store.append(KEY, step(1), expected_last_seq=None, max_len=5, ttl_s=0.2)
    assert result.status is AppendStatus.APPENDED
    assert await seqs_of(store, KEY) == [1]
    await asyncio.sleep(0.35)
    assert await store.read(KEY) == []
    # Expired means new: it expects None again, and its old seqs are accepted again.
    result = await store.append(KEY, step(0), expected_last_seq=None, max_len=5, ttl_s=0.2)
    assert result.status is AppendStatus.APPENDED


async def test_append_refreshes_the_ttl_of_the_whole_window(store: WindowStore) -> None:
    await store.append(KEY, step(1), expected_last_seq=None, max_len=5, ttl_s=0.4)
    await asyncio.sleep(0.25)
    await store.append(KEY, step(2), expected_last_seq=1, max_len=5, ttl_s=0.4)
    await asyncio.sleep(0.25)  # past step 1's own TTL, within the refreshed one
    assert await seqs_of(store, KEY) == [1, 2]
    await asyncio.sleep(0.3)
    assert await store.read(KEY) == []


async def test_concurrent_writers_on_one_session(store: WindowStore) -> None:
    """50 writers race on one session, each retrying on RACED from a fresh read (optimistic concurrency)."""
    max_len = 8
    payloads = {seq: os.urandom(4096) for seq in range(1, 51)}

    def payload_step(seq: int) -> StoredStep:
        return StoredStep(seq=seq, digest=f"d{seq}", record=payloads[seq], decision=payloads[seq][:64])

    outcomes: dict[int, AppendStatus] = {}
    raced = 0

    async def writer(seq: int) -> None:
        nonlocal raced
        while True:
            window = await store.read(KEY)
            await asyncio.sleep(0)  # let the others run between this read and the append
            last = window[-1].seq if window else None
            result = await store.append(
                KEY, payload_step(seq), expected_last_seq=last, max_len=max_len, ttl_s=TTL_S
            )
            if result.status is not AppendStatus.RACED:
                outcomes[seq] = result.status
                return
            raced += 1

    seqs = list(payloads)
    random.Random(1).shuffle(seqs)
    # Open a pooled client's connections first (a Sentinel one asks the sentinels for the master on each):
    # writers that each waited for a connection of their own could run one after another and never race.
    await asyncio.gather(*(store.read(KEY) for _ in seqs))
    await asyncio.gather(*(writer(seq) for seq in seqs))

    assert len(outcomes) == 50
    assert set(outcomes.values()) <= {AppendStatus.APPENDED, AppendStatus.STALE}
    accepted = sorted(seq for seq, status in outcomes.items() if status is AppendStatus.APPENDED)
    assert 50 in accepted  # nothing can make the highest seq stale
    assert raced > 0  # the race really happened
    window = await store.read(KEY)
    assert [s.seq for s in window] == accepted[-max_len:]  # strictly increasing, no duplicate
    assert window == [payload_step(s.seq) for s in window]  # every step whole


async def test_many_sessions_concurrently(store: WindowStore) -> None:
    keys = [SessionKey(f"tenant-{t}", f"session-{s}") for t in range(2) for s in range(50)]

    async def drive(key: SessionKey) -> None:
        last: int | None = None
        for seq in range(1, 11):
            s = step(seq, tag=key.tenant + key.session)
            result = await store.append(key, s, expected_last_seq=last, max_len=4, ttl_s=TTL_S)
            assert result.status is AppendStatus.APPENDED
            last = seq

    await asyncio.gather(*(drive(key) for key in keys))
    windows = await asyncio.gather(*(store.read(key) for key in keys))
    for key, window in zip(keys, windows, strict=True):
        assert window == [step(seq, tag=key.tenant + key.session) for seq in (7, 8, 9, 10)]


async def test_opaque_payloads_round_trip(store: WindowStore) -> None:
    # Empty, binary and large payloads, and a digest with non-ASCII characters.
    steps = [
        StoredStep(seq=1, digest="é" * 20, record=b"", decision=b""),
        StoredStep(seq=2, digest="x", record=b"\x00\x01" * 100_000, decision=b"\xff" * 1000),
        StoredStep(seq=2**53 - 1, digest="max", record=b"{}", decision=b":"),
    ]
    last: int | None = None
    for s in steps:
        assert (
            await store.append(KEY, s, expected_last_seq=last, max_len=5, ttl_s=TTL_S)
        ).status == "APPENDED"
        last = s.seq
    assert await store.read(KEY) == steps


async def test_invalid_arguments_are_rejected(store: WindowStore) -> None:
    bad_kwargs: list[dict[str, object]] = [
        {"max_len": 0},
        {"ttl_s": 0},
        {"ttl_s": float("nan")},
        {"ttl_s": float("inf")},
        {"expected_last_seq": -1},
        {"expected_last_seq": True},
    ]
    for bad in bad_kwargs:
        kwargs: dict[str, object] = {"expected_last_seq": None, "max_len": 5, "ttl_s": TTL_S, **bad}
        with pytest.raises(InvalidInput):
            await store.append(KEY, step(1), **kwargs)  # type: ignore[arg-type]
    assert await store.read(KEY) == []


def test_invalid_keys_and_steps_are_rejected() -> None:
    for tenant, session in (("", "s"), ("t", ""), ("t", "s" * 257)):
        with pytest.raises(InvalidInput):
            SessionKey(tenant, session)
    for seq, digest in ((-1, "d"), (2**53, "d"), (1, ""), (1, "d" * 257)):
        with pytest.raises(InvalidInput):
            StoredStep(seq=seq, digest=digest, record=b"", decision=b"")
    with pytest.raises(InvalidInput):
        StoredStep(seq=1, digest="d", record="not bytes", decision=b"")  # type: ignore[arg-type]


# --- MemoryWindowStore --------------------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


async def test_memory_evicts_least_recently_appended_session_when_full() -> None:
    store = MemoryWindowStore(max_sessions=3)
    keys = [SessionKey("t", f"s{i}") for i in range(4)]
    for key in keys[:3]:
        await append_chain(store, key, [1])
    await store.append(keys[0], step(2), expected_last_seq=1, max_len=5, ttl_s=TTL_S)  # s0 is now the newest
    await append_chain(store, keys[3], [1])
    assert len(store) == 3
    assert await store.read(keys[1]) == []  # s1 was the least recently appended
    assert [await seqs_of(store, k) for k in (keys[0], keys[2], keys[3])] == [[1, 2], [1], [1]]


async def test_memory_sweeps_idle_sessions_without_reading_them() -> None:
    clock = FakeClock()
    store = MemoryWindowStore(clock=clock)
    for i in range(10):
        await store.append(SessionKey("t", f"idle{i}"), step(1), expected_last_seq=None, max_len=5, ttl_s=1.0)
    await store.append(SessionKey("t", "long"), step(1), expected_last_seq=None, max_len=5, ttl_s=60.0)
    assert len(store) == 11
    clock.now += 2.0
    await store.append(SessionKey("t", "busy"), step(1), expected_last_seq=None, max_len=5, ttl_s=1.0)
    assert len(store) == 2  # the idle ones are gone; the long-lived one and the new one remain
    assert await seqs_of(store, SessionKey("t", "long")) == [1]


async def test_memory_expires_lazily_on_read_and_reset() -> None:
    clock = FakeClock()
    store = MemoryWindowStore(clock=clock)
    other = SessionKey("t", "other")
    await append_chain(store, KEY, [1])
    await append_chain(store, other, [1])
    clock.now += TTL_S + 1
    assert await store.read(KEY) == []
    assert await store.reset(other) is False  # it had expired: nothing live was deleted
    assert len(store) == 0


async def test_memory_close_drops_everything() -> None:
    async with MemoryWindowStore() as store:
        await append_chain(store, KEY, [1])
    assert len(store) == 0


def test_memory_rejects_a_non_positive_session_bound() -> None:
    with pytest.raises(InvalidInput):
        MemoryWindowStore(max_sessions=0)
