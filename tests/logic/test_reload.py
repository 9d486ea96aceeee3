"""Rule reloads of the logic core: validated before the swap (a bad file leaves the old rules in force), one
atomic swap, and a step in flight finishes on, and reports, the rules it began with."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from pathlib import Path

import pytest

from services.core.domain import Decision, Step
from services.core.errors import RuleError
from services.logic.core import LogicCore
from services.logic.engine import SafetyLogic
from services.logic.rules import rules_version
from services.logic.settings import DEFAULT_RULES, LogicSettings
from services.logic.store import MemoryWindowStore, SessionKey, StoredStep

RULES_A = DEFAULT_RULES.read_text(encoding="utf-8")
RULES_B = RULES_A.replace('"Red light detected."', '"Red light (rule set B)."')
BAD = RULES_A + "\nSolid_Red_Lite => stop_for_red.\n"


def _red(seq: int, session: str = "s1") -> Step:
    return Step.model_validate(
        {
            "session_id": session,
            "seq": seq,
            "timestamp": seq * 0.1,
            "action": {"lateral": "straight", "longitudinal": "accelerate"},
            "environment": {"traffic_light": "red"},
        }
    )


def _reason(decision: Decision) -> str:
    (violated,) = [v for v in decision.violated if v.constraint == "stop_for_red"]
    return violated.reason


def _core(path: Path, store: MemoryWindowStore | None = None) -> LogicCore:
    path.write_text(RULES_A, encoding="utf-8")
    settings = LogicSettings(rules_path=path)
    return LogicCore(SafetyLogic.from_settings(settings), store if store is not None else MemoryWindowStore())


async def test_a_valid_file_is_put_in_force(tmp_path: Path) -> None:
    path = tmp_path / "rules.mln"
    core = _core(path)
    before = (await core.update("t", _red(1))).decision
    path.write_text(RULES_B, encoding="utf-8")
    info = await core.reload_rules()
    after = (await core.update("t", _red(2))).decision
    assert RULES_B != RULES_A
    assert before.rules_version == rules_version(RULES_A) and _reason(before) == "Red light detected."
    assert info.version == after.rules_version == rules_version(RULES_B) == (await core.rules()).version
    assert _reason(after) == "Red light (rule set B)."
    assert core.metrics.rules_reloads.labels("reloaded")._value.get() == 1  # type: ignore[attr-defined]
    info_series = {s.labels["version"]: s.value for s in core.metrics.rules_info.collect()[0].samples}
    assert info_series == {rules_version(RULES_B): 1.0}  # only the rules in force


async def test_an_invalid_file_is_rejected_and_the_old_rules_stay(tmp_path: Path) -> None:
    path = tmp_path / "rules.mln"
    core = _core(path)
    path.write_text(BAD, encoding="utf-8")
    with pytest.raises(RuleError) as err:
        await core.reload_rules()
    # The error a server gives is the one `guardad rules check` gives: both load with SafetyLogic.from_file.
    with pytest.raises(RuleError) as offline:
        SafetyLogic.from_file(path, LogicSettings())
    assert err.value.message == offline.value.message
    assert err.value.message.startswith(f"{path}:{BAD.count(chr(10))}:1: unknown predicate 'Solid_Red_Lite'")
    assert (await core.rules()).version == rules_version(RULES_A)
    decision = (await core.update("t", _red(1))).decision
    assert decision.rules_version == rules_version(RULES_A) and _reason(decision) == "Red light detected."
    assert core.metrics.rules_reloads.labels("rejected")._value.get() == 1  # type: ignore[attr-defined]
    path.unlink()  # a file gone is refused the same way
    with pytest.raises(RuleError):
        await core.reload_rules()
    assert (await core.rules()).version == rules_version(RULES_A)


class PausingStore(MemoryWindowStore):
    """Runs ``during_read`` inside the first read: a reload lands while a step is between start and decision."""

    def __init__(self) -> None:
        super().__init__()
        self.during_read: Callable[[], Awaitable[None]] | None = None

    async def read(self, key: SessionKey) -> list[StoredStep]:
        hook, self.during_read = self.during_read, None
        if hook is not None:
            await hook()
        return await super().read(key)


async def test_a_step_in_flight_finishes_on_the_rules_it_began_with(tmp_path: Path) -> None:
    path = tmp_path / "rules.mln"
    store = PausingStore()
    core = _core(path, store)

    async def reload_to_b() -> None:
        path.write_text(RULES_B, encoding="utf-8")
        assert (await core.reload_rules()).version == rules_version(RULES_B)

    store.during_read = reload_to_b
    in_flight = (await core.update("t", _red(1))).decision
    # Decided after the swap, but on the rules it started with: version and content both A's.
    assert in_flight.rules_version == rules_version(RULES_A) and _reason(in_flight) == "Red light detected."
    assert (await core.rules()).version == rules_version(RULES_B)
    nxt = (await core.update("t", _red(2))).decision
    assert nxt.rules_version == rules_version(RULES_B) and _reason(nxt) == "Red light (rule set B)."
