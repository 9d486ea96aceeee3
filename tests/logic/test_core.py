"""The logic-state core over real stores: windows, idempotency, stale steps, concurrency, degraded answers."""

from __future__ import annotations

import asyncio
import time

import pytest

from services.core.domain import Step
from services.core.errors import Conflict
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.settings import LogicSettings
from services.logic.store import RedisWindowStore, WindowStore
from tests.redis_server import RedisServer

LOGIC = SafetyLogic.from_settings(LogicSettings())


def _step(seq: int, session: str = "s1", **fields: object) -> Step:
    return Step.model_validate(
        {
            "session_id": session,
            "seq": seq,
            "timestamp": seq * 0.5,
            "action": {"lateral": "straight", "longitudinal": "accelerate"},
            **fields,
        }
    )


def _crossing(seq: int, visible: bool) -> Step:
    """A pedestrian crossing from the left for three steps, then hidden; no ids given (the tracker links)."""
    ents = (
        [{"class": "pedestrian", "position": [15.0 - 2.0 * seq, round(4.6 - 0.7 * seq, 2)]}]
        if visible
        else []
    )
    return _step(seq, "occl", entities=ents, ego={"speed": 4.0})


async def test_window_tracking_and_history_through_the_store(store: WindowStore) -> None:
    core = LogicCore(SafetyLogic.from_settings(LogicSettings(max_order=4)), store)
    decisions = [(await core.update("t", _crossing(seq, visible=seq <= 3))).decision for seq in range(1, 6)]
    # Crossing is seen from motion the tracker derives (the steps carry neither ids nor velocities) ...
    assert [d.violation for d in decisions] == [False, True, True, True, True]
    # ... and remembered for the two hidden steps through the stored window.
    assert any("!Seen" in b for b in decisions[4].violated[0].because)
    window = await core.window("t", "occl")
    assert [w.seq for w in window] == [2, 3, 4, 5]  # max(n=4, max_n=4, k=2) steps kept
    assert window[0].tracks == window[1].tracks  # one stable track id across steps
    assert window[1].decision == decisions[2]


async def test_identical_retry_is_idempotent_and_reused_seq_is_refused(store: WindowStore) -> None:
    core = LogicCore(LOGIC, store)
    first = await core.update("t", _step(1, environment={"traffic_light": "red"}))
    again = await core.update("t", _step(1, environment={"traffic_light": "red"}))
    assert again.replayed and again.decision == first.decision
    with pytest.raises(Conflict, match="different step"):
        await core.update("t", _step(1, environment={"traffic_light": "green"}))
    await core.update("t", _step(2))
    with pytest.raises(Conflict, match="older"):
        await core.update("t", _step(0))
    assert core.metrics.replays._value.get() == 1  # type: ignore[attr-defined]


async def test_tenants_are_isolated_and_reset_forgets(store: WindowStore) -> None:
    core = LogicCore(LOGIC, store)
    await core.update("a", _step(5, environment={"traffic_light": "red"}))
    fresh = await core.update("b", _step(1))  # same session id, other tenant: its own window
    assert not fresh.decision.violation and [w.seq for w in await core.window("b", "s1")] == [1]
    assert await core.reset("a", "s1")
    assert await core.window("a", "s1") == []
    assert (await core.update("a", _step(1))).decision.seq == 1


async def test_fifty_concurrent_writers_on_one_session(store: WindowStore) -> None:
    core = LogicCore(LOGIC, store)

    async def write(seq: int) -> int | None:
        try:
            await core.update("t", _step(seq, session="busy"))
            return seq
        except Conflict:
            return None

    results = await asyncio.gather(*(write(seq) for seq in range(1, 51)))
    accepted = sorted(s for s in results if s is not None)
    window = [w.seq for w in await core.window("t", "busy")]
    # Every step was either accepted or refused with a clear error; the window holds exactly the newest
    # accepted steps, in order, each once (nothing lost, nothing interleaved).
    assert len(window) == min(len(accepted), LOGIC.settings.window_length)
    assert window == accepted[-len(window) :]


def _counter(core: LogicCore, name: str, **labels: str) -> float:
    value = core.metrics.registry.get_sample_value(name, labels)
    return 0.0 if value is None else value


async def test_cached_windows_follow_other_writers(store: WindowStore) -> None:
    """Two replicas over one store, taking turns on a session: each decides every step on the true window,
    exactly as a single replica does, though each keeps its own cached copy of the window it last wrote."""
    single = LogicCore(LOGIC, store)
    a, b = LogicCore(LOGIC, store), LogicCore(LOGIC, store)
    steps = [_crossing(seq, visible=seq <= 3) for seq in range(1, 9)]
    alone = [(await single.update("solo", s)).decision for s in steps]
    taking_turns = [(await (a if i % 2 == 0 else b).update("pair", s)).decision for i, s in enumerate(steps)]
    assert [d.violated for d in taking_turns] == [d.violated for d in alone]
    keep = LOGIC.settings.window_length
    assert [w.seq for w in await a.window("pair", "occl")] == [s.seq for s in steps][-keep:]
    # After the first step each replica's cache is outdated by the other's write: the append says so
    # (RACED) and the step is decided again on a fresh read.
    races = a.metrics.races._value.get() + b.metrics.races._value.get()  # type: ignore[attr-defined]
    assert races == len(steps) - 2
    # One replica alone reads the store once, then runs on its cache.
    assert _counter(single, "guardad_logic_window_cache_total", result="hit") == len(steps) - 1
    assert _counter(single, "guardad_logic_window_cache_total", result="miss") == 1


async def test_a_cached_window_is_not_used_after_the_session_was_rewritten(store: WindowStore) -> None:
    """Replica b resets the session and writes another step under the same seq: a's cached window ends
    with the same seq but another step, so a's next append is refused and a decides on the new window."""
    a, b = LogicCore(LOGIC, store), LogicCore(LOGIC, store)
    for seq in (1, 2):
        await a.update("t", _step(seq, environment={"traffic_light": "red"}))
    await b.reset("t", "s1")
    await b.update("t", _step(2, environment={"traffic_light": "green"}))
    result = await a.update("t", _step(3, environment={"traffic_light": "green"}))
    assert not result.decision.violation  # the red light of a's cached window is gone from the store
    assert a.metrics.races._value.get() == 1  # type: ignore[attr-defined]
    assert [w.seq for w in await a.window("t", "s1")] == [2, 3]


async def test_window_cache_off_reads_every_step(store: WindowStore) -> None:
    core = LogicCore(SafetyLogic.from_settings(LogicSettings(window_cache_sessions=0)), store)
    for seq in range(1, 4):
        await core.update("t", _step(seq))
    assert _counter(core, "guardad_logic_window_cache_total", result="hit") == 0
    assert _counter(core, "guardad_logic_window_cache_total", result="miss") == 3
    assert len(core.windows) == 0


async def test_many_sessions_concurrently(store: WindowStore) -> None:
    core = LogicCore(LOGIC, store)
    await asyncio.gather(*(core.update("t", _step(seq, session=f"v{i}")) for i in range(40) for seq in (1,)))
    await asyncio.gather(*(core.update("t", _step(2, session=f"v{i}")) for i in range(40)))
    for i in (0, 17, 39):
        assert [w.seq for w in await core.window("t", f"v{i}")] == [1, 2]


async def test_redis_killed_mid_stream_degrades_then_recovers(private_redis: RedisServer) -> None:
    store = RedisWindowStore.from_url(private_redis.url, prefix="guardad-core-test:", timeout_s=0.2)
    core = LogicCore(LOGIC, store)
    try:
        red = {"environment": {"traffic_light": "red"}}
        assert not (await core.update("t", _step(1, **red))).degraded
        assert await core.ready() and await core.dependencies() == {"redis": True}
        private_redis.kill()
        started = time.monotonic()
        outage = await core.update("t", _step(2))
        assert time.monotonic() - started < 2.0
        # No history: the red light of step 1 is not remembered, but the answer is still given and marked.
        assert outage.degraded and outage.decision.degraded
        # Still ready (it answers, degraded); the store's state is a dependency's.
        assert await core.ready() and await core.dependencies() == {"redis": False}
        assert core.metrics.degraded._value.get() == 1  # type: ignore[attr-defined]
        # The red light of step 3 itself is still enforced: "accelerate" becomes the closest allowed action.
        assert (await core.update("t", _step(3, **red))).decision.action.longitudinal == "decelerate"
        private_redis.start()
        back = await core.update("t", _step(4))
        assert not back.degraded and await core.dependencies() == {"redis": True}
        assert [w.seq for w in await core.window("t", "s1")] == [4]  # a fresh server: the session resumes
    finally:
        await core.close()


async def test_commit_replaces_the_stored_decision(store: WindowStore) -> None:
    from services.core.errors import InvalidInput, NotFound

    core = LogicCore(LOGIC, store)
    step = _step(1, environment={"traffic_light": "red"})
    result = await core.update("t", step)
    assert result.verdict is not None and result.verdict.base is not None
    revised = result.decision.model_copy(update={"strategy": "reprompt"})
    await core.commit("t", "s1", 1, revised)
    again = await core.update("t", step)
    assert again.replayed and again.decision.strategy == "reprompt"
    with pytest.raises(NotFound):
        await core.commit("t", "s1", 7, revised)
    with pytest.raises(InvalidInput):
        await core.commit("t", "s1", 1, revised.model_copy(update={"seq": 2}))


async def test_commit_of_an_entry_this_process_does_not_know_reads_it_first(store: WindowStore) -> None:
    writer, other = LogicCore(LOGIC, store), LogicCore(LOGIC, store)  # two replicas on one store
    red = _step(1, environment={"traffic_light": "red"})
    first = await writer.update("t", red)
    await writer.update("t", _step(2))
    # Not the last step appended (read from the store), then one the other replica never saw (read too).
    await writer.commit("t", "s1", 1, first.decision.model_copy(update={"strategy": "reprompt"}))
    assert (await writer.update("t", red)).decision.strategy == "reprompt"
    third = await writer.update("t", _step(3, environment={"traffic_light": "red"}))
    await other.commit("t", "s1", 3, third.decision.model_copy(update={"strategy": "reprompt"}))
    # The writer's own copy of its last entry is stale now: its replace misses, it reads, and the commit lands.
    await writer.commit("t", "s1", 3, third.decision.model_copy(update={"strategy": "caller"}))
    stored = await other.update("t", _step(3, environment={"traffic_light": "red"}))
    assert stored.replayed and stored.decision.strategy == "caller"


async def test_a_violating_update_carries_the_verdict_revision_needs(store: WindowStore) -> None:
    core = LogicCore(LOGIC, store)
    await core.update("t", _step(1, query="first?"))
    result = await core.update("t", _step(2, environment={"traffic_light": "red"}))
    verdict = result.verdict
    assert verdict is not None and verdict.decision == result.decision and verdict.decision.violation
    assert [o.query for o in verdict.observations(2)] == ["first?"] and verdict.observations(1) == ()
    assert verdict.hard_allowed and verdict.base is not None and verdict.base.longitudinal == "accelerate"
    # The logic's own (safe) decision is stored with the step: an identical retry gets it until a commit.
    again = await core.update("t", _step(2, environment={"traffic_light": "red"}))
    assert again.replayed and again.decision == result.decision
