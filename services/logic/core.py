"""The logic-state service core: a session's window in the store, tracking, the safety logic, idempotency.

No transport code here: REST routes and the gRPC servicer convert their wire types and call this.
"""

from __future__ import annotations

import asyncio
import functools
import hashlib
import logging
import time
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

from services.core import action_space, tracing
from services.core.domain import Action, Decision, RuleSetInfo, RulesReloaded, Step, Strategy
from services.core.errors import Conflict, GuardError, InvalidInput, NotFound, NotReady
from services.core.fallback import caller_answer, conservative_decision, decided
from services.core.metrics import set_build_info
from services.core.version import SERVER_VERSION
from services.logic.engine import Assessment, SafetyLogic, StepRecord
from services.logic.metrics import LogicMetrics
from services.logic.settings import LogicSettings
from services.logic.store import (
    AppendStatus,
    MemoryWindowStore,
    RedisWindowStore,
    SessionKey,
    StoredStep,
    WindowStore,
)
from services.logic.tracking import Tracker, TrackerSettings

log = logging.getLogger("guardad.logic")


@dataclass(frozen=True, slots=True)
class Verdict:
    """What revision needs of a decided step, the same in process and over the wire: the logic's decision,
    the actions the active constraints allow, and the window's earlier steps as sent."""

    step: Step
    decision: Decision
    hard_allowed: int
    soft_allowed: int
    earlier: tuple[str, ...] = ()  # JSON of the window's earlier steps, oldest first

    @property
    def base(self) -> Action | None:
        b = self.decision.base_action
        return None if b is None else Action(lateral=b.lateral, longitudinal=b.longitudinal)

    def observations(self, k: int) -> tuple[Step, ...]:
        """The last ``k - 1`` earlier steps: with the current one, the model's last k observations."""
        if k <= 1:
            return ()
        return tuple(_observation(o) for o in self.earlier[-(k - 1) :])


@functools.lru_cache(maxsize=1024)
def _observation(step_json: str) -> Step:
    """An earlier step as sent, parsed once: a violation after a violation shows the model the same steps
    again, and the (frozen) steps are safe to share."""
    return Step.model_validate_json(step_json)


_MAX_RACES = 16  # optimistic-concurrency retries before a step is refused as contended


@dataclass(frozen=True, slots=True)
class LogicResult:
    """The outcome of one update: the decision, and how it was reached."""

    decision: Decision
    verdict: Verdict | None  # None when the decision was replayed from the store
    replayed: bool  # an identical retry: the stored decision is returned again
    degraded: bool  # the store was unreachable: decided without history, conservatively


@dataclass(frozen=True, slots=True)
class WindowEntry:
    """One stored step of a session's window, as the API shows it."""

    seq: int
    timestamp: float
    z: tuple[str, ...]
    active: tuple[str, ...]
    tracks: tuple[str, ...]
    decision: Decision


@dataclass(frozen=True, slots=True)
class _Window:
    """A session's window as this process last wrote it: the decoded records, and its last step's seq and
    digest (the append's expectation) and stored entry (what a commit of its revised decision replaces, without
    reading it back; replays read)."""

    history: tuple[StepRecord, ...]
    last_seq: int
    last_digest: str
    last_entry: StoredStep


class WindowCache:
    """The windows this process wrote last, least recently used evicted past ``max_sessions``.

    Only an optimisation: a cached window is used for a step after its last seq, and the append that
    follows carries the cached last step (seq and digest) as its expectation, so if anything else wrote
    the session meanwhile (another replica, a reset, expiry, a Redis restart) the store answers RACED and
    the step is decided again on a fresh read. Replays and older seqs always read the store."""

    def __init__(self, max_sessions: int) -> None:
        self.max_sessions = max_sessions
        self._windows: OrderedDict[SessionKey, _Window] = OrderedDict()

    def get(self, key: SessionKey) -> _Window | None:
        window = self._windows.get(key)
        if window is not None:
            self._windows.move_to_end(key)
        return window

    def put(self, key: SessionKey, window: _Window) -> None:
        if self.max_sessions <= 0:
            return
        self._windows[key] = window
        self._windows.move_to_end(key)
        while len(self._windows) > self.max_sessions:
            self._windows.popitem(last=False)

    def drop(self, key: SessionKey) -> None:
        self._windows.pop(key, None)

    def __len__(self) -> int:
        return len(self._windows)


def step_digest(step: Step) -> str:
    """Content hash of a step as sent (canonical JSON), so retries can be recognised."""
    return _digest(step.model_dump_json())


def _digest(step_json: str) -> str:
    return hashlib.blake2b(step_json.encode(), digest_size=16).hexdigest()


@dataclass(frozen=True, slots=True)
class RuleSets:
    """The rule sets in force: the default (GUARDAD_LOGIC_RULES_PATH) and each tenant's own
    (GUARDAD_LOGIC_TENANT_RULES), loaded together and replaced together."""

    default: SafetyLogic
    tenants: Mapping[str, SafetyLogic] = field(default_factory=dict)

    @classmethod
    def load(cls, settings: LogicSettings) -> RuleSets:
        """Every rule file the settings name, read, validated and compiled as ``guardad rules check`` does; the
        first that is not valid raises its RuleError (or TooLarge), so either all of them load or none does. A
        file named more than once is compiled once."""
        compiled: dict[Path, SafetyLogic] = {}

        def load(path: Path) -> SafetyLogic:
            if path not in compiled:
                compiled[path] = SafetyLogic.from_file(path, settings)
            return compiled[path]

        default = load(settings.rules_path)
        return cls(default, {tenant: load(path) for tenant, path in settings.tenant_rules})

    def of(self, tenant: str) -> SafetyLogic:
        """The rules ``tenant``'s steps are decided on."""
        return self.tenants.get(tenant, self.default)

    @property
    def versions(self) -> set[str]:
        return {self.default.rules.version, *(logic.rules.version for logic in self.tenants.values())}

    def reloaded(self) -> RulesReloaded:
        return RulesReloaded(
            **dict(self.default.describe()),
            tenants={tenant: logic.rules.version for tenant, logic in self.tenants.items()},
        )


def make_store(settings: LogicSettings) -> WindowStore:
    if settings.store == "redis":
        return RedisWindowStore.from_topology(
            settings.redis_topology,
            prefix=settings.redis_prefix,
            timeout_s=settings.redis_timeout_s,
            max_connections=settings.redis_max_connections,
            wait_replicas=settings.redis_wait_replicas,
            wait_timeout_s=settings.redis_wait_timeout_s,
        )
    return MemoryWindowStore(max_sessions=settings.memory_max_sessions)


class LogicCore:
    """update / reset / window / ready, over any :class:`WindowStore`."""

    def __init__(
        self,
        logic: SafetyLogic,
        store: WindowStore,
        *,
        tenants: Mapping[str, SafetyLogic] | None = None,
        tracker: Tracker | None = None,
        metrics: LogicMetrics | None = None,
    ) -> None:
        """``logic``: the default rules; ``tenants``: each tenant's own (None: the files the settings'
        tenant_rules name, loaded now)."""
        self.settings = logic.settings
        if tenants is None:
            tenants = RuleSets.load(self.settings).tenants if self.settings.tenant_rules else {}
        # The rules in force, replaced whole by reload_rules. Each call reads it once and decides on the rules it
        # took to the end, so a step in flight during a reload finishes on (and reports) the rules it began with.
        self.rule_sets = RuleSets(logic, tenants)
        self.store = store
        self.tracker = tracker or Tracker(
            TrackerSettings(
                max_distance_m=self.settings.tracker_max_distance_m,
                max_missed_steps=self.settings.tracker_max_missed_steps,
            )
        )
        self.metrics = metrics or LogicMetrics()
        for version in self.rule_sets.versions:
            self.metrics.rules_info.labels(version).set(1)
        set_build_info(self.metrics.build_info, SERVER_VERSION, logic.rules.version)
        self.windows = WindowCache(self.settings.window_cache_sessions)

    @classmethod
    def from_settings(cls, settings: LogicSettings, *, metrics: LogicMetrics | None = None) -> LogicCore:
        """The core over every rule file the settings name (a bad one raises its RuleError before the store is
        built) and their store."""
        rules = RuleSets.load(settings)
        return cls(rules.default, make_store(settings), tenants=rules.tenants, metrics=metrics)

    @property
    def logic(self) -> SafetyLogic:
        """The default rules (of every tenant without rules of its own)."""
        return self.rule_sets.default

    async def update(self, tenant: str, step: Step, *, order: int | None = None) -> LogicResult:
        """Decide one step against its session's window and append it, with the decision, atomically.

        The gateway revises a violating decision afterwards and stores the final one with :meth:`commit`
        (the same order in process and over the wire). ``order`` may not exceed the settings' max_order: the
        window keeps that many steps, so a larger n could not see n steps."""
        limit = self.settings.window_length
        if order is not None and order > limit:
            raise InvalidInput(
                f"options.n is {order}; this server keeps windows of {limit} steps (GUARDAD_LOGIC_MAX_N), so n "
                "may be at most that"
            )
        logic = self.rule_sets.of(tenant)  # this step's rules, whatever a reload does meanwhile
        key = SessionKey(tenant, step.session_id)
        step_json = step.model_dump_json()
        digest = _digest(step_json)
        cached = self.windows.get(key)
        if cached is not None and step.seq <= cached.last_seq:
            cached = None  # a retry or an older seq: only the store can say which
        for _ in range(_MAX_RACES):
            last: tuple[int, str] | None  # the window's last step (seq, digest), the append's expectation
            if cached is not None:
                history, last = cached.history, (cached.last_seq, cached.last_digest)
                self.metrics.window_cache.labels("hit").inc()
            else:
                try:
                    with tracing.span("store.read"):
                        stored = tuple(await self.store.read(key))
                except NotReady:
                    self.windows.drop(key)
                    return self._degraded(logic, step, order)
                for entry in stored:
                    if entry.seq == step.seq:
                        return self._replay(entry, digest, step)
                if stored and step.seq < stored[-1].seq:
                    self.metrics.rejected.labels("stale").inc()
                    raise Conflict(
                        f"session {step.session_id!r}: seq {step.seq} is older than the last step's seq {stored[-1].seq}"
                    )
                history = tuple(StepRecord.from_bytes(entry.record) for entry in stored)
                last = (stored[-1].seq, stored[-1].digest) if stored else None
                self.metrics.window_cache.labels("miss").inc()
            cached = None  # a second pass (RACED) reads the store
            assessment, decision = self._decide(logic, step, list(history), order)
            verdict = Verdict(
                step,
                decision,
                assessment.hard_allowed,
                assessment.soft_allowed,
                tuple(r.observation for r in history if r.observation is not None),
            )
            record = replace(assessment.record, observation=step_json)
            candidate = StoredStep(step.seq, digest, record.to_bytes(), decision.model_dump_json().encode())
            try:
                with tracing.span("store.append"):
                    result = await self.store.append(
                        key,
                        candidate,
                        expected_last_seq=last[0] if last else None,
                        expected_last_digest=last[1] if last else None,
                        max_len=self.settings.window_length,
                        ttl_s=self.settings.session_ttl_s,
                    )
            except NotReady:
                self.windows.drop(key)
                return self._degraded(logic, step, order)
            if result.status is AppendStatus.APPENDED:
                # The store's window ended with ``last`` before this append (it checked): this is its window now.
                keep = self.settings.window_length
                self.windows.put(key, _Window((*history, record)[-keep:], step.seq, digest, candidate))
                self.metrics.decisions.labels("violation" if decision.violation else "ok").inc()
                return LogicResult(decision, verdict, replayed=False, degraded=False)
            self.windows.drop(key)
            if result.status is AppendStatus.DUPLICATE and result.existing is not None:
                return self._replay(result.existing, digest, step)
            if result.status is AppendStatus.SEQ_CONFLICT:
                self.metrics.rejected.labels("seq_conflict").inc()
                raise Conflict(
                    f"session {step.session_id!r}: seq {step.seq} was already used for a different step"
                )
            if result.status is AppendStatus.STALE:
                self.metrics.rejected.labels("stale").inc()
                raise Conflict(
                    f"session {step.session_id!r}: seq {step.seq} is not after the last step's seq {result.last_seq}"
                )
            self.metrics.races.inc()  # RACED: another writer appended first; decide again on the new window
        self.metrics.rejected.labels("contended").inc()
        raise Conflict(f"session {step.session_id!r}: too many concurrent writers; retry the step")

    async def resubmit(self, tenant: str, step: Step) -> LogicResult:
        """Caller-side re-query: the caller's own revised action for a seq that was answered with a violation.

        The action is checked against the constraints that were active for that seq; a safe one is accepted
        (strategy "caller"); an unsafe or unreadable one leaves the safe answer already given for that seq (the
        revision's fallback). The stored decision is updated, so a retry of the resubmission gets the same
        answer."""
        key = SessionKey(tenant, step.session_id)
        digest = step_digest(step)
        with tracing.span("store.read"):
            stored = await self.store.read(key)
        entry = next((e for e in stored if e.seq == step.seq), None)
        if entry is None:
            raise NotFound(f"session {step.session_id!r}: no stored decision for seq {step.seq} to revise")
        if entry.digest == digest:
            return self._replay(entry, digest, step)
        previous = Decision.model_validate_json(entry.decision)
        if not previous.violation:
            raise Conflict(
                f"session {step.session_id!r}: seq {step.seq} needed no revision; nothing to resubmit"
            )
        record = StepRecord.from_bytes(entry.record)
        logic = self.rule_sets.of(tenant)
        accepted = caller_answer(step.action, action_space.safe_mask(*logic.allowed_masks(record.active)))
        if accepted is not None:
            action = decided(accepted, step.action.text)
            strategy: Strategy = "caller"
        else:
            action, strategy = previous.action, "conservative"
        # Checked against the constraints of the rules in force now (by name): it reports their version.
        update = {
            "action": action,
            "strategy": strategy,
            "revised": True,
            "rules_version": logic.rules.version,
        }
        decision = previous.model_copy(update=update)
        replacement = StoredStep(step.seq, digest, entry.record, decision.model_dump_json().encode())
        with tracing.span("store.replace"):
            replaced = await self.store.replace(key, entry, replacement)
        if not replaced:
            raise Conflict(f"session {step.session_id!r}: seq {step.seq} changed meanwhile; retry")
        return LogicResult(decision, None, replayed=False, degraded=False)

    async def commit(self, tenant: str, session_id: str, seq: int, decision: Decision) -> None:
        """Replace the stored decision of ``seq`` with the gateway's revised one, so an identical retry gets it.

        The entry this process appended last is replaced as it knows it (one write, no read); anything else,
        or an entry that changed meanwhile, is read from the store first."""
        key = SessionKey(tenant, session_id)
        encoded = decision.model_dump_json().encode()
        cached = self.windows.get(key)
        if cached is not None and cached.last_seq == seq:
            if decision.seq != seq or decision.session_id != session_id:
                raise InvalidInput("the decision to commit belongs to another step")
            known = cached.last_entry
            replacement = StoredStep(seq, known.digest, known.record, encoded)
            with tracing.span("store.replace"):
                if await self.store.replace(key, known, replacement):
                    self.windows.put(key, replace(cached, last_entry=replacement))
                    return
            self.windows.drop(key)  # another writer came in between: the store says what is there
        with tracing.span("store.read"):
            stored = await self.store.read(key)
        entry = next((e for e in stored if e.seq == seq), None)
        if entry is None:
            raise NotFound(f"session {session_id!r}: no stored step with seq {seq}")
        if decision.seq != seq or decision.session_id != session_id:
            raise InvalidInput("the decision to commit belongs to another step")
        replacement = StoredStep(seq, entry.digest, entry.record, encoded)
        with tracing.span("store.replace"):
            replaced = await self.store.replace(key, entry, replacement)
        if not replaced:
            raise Conflict(f"session {session_id!r}: seq {seq} changed meanwhile; retry")

    async def reset(self, tenant: str, session_id: str) -> bool:
        """Forget a session's window; True if there was one."""
        key = SessionKey(tenant, session_id)
        self.windows.drop(key)
        return await self.store.reset(key)

    async def window(self, tenant: str, session_id: str) -> list[WindowEntry]:
        """The stored steps of a session, oldest first."""
        out = []
        for entry in await self.store.read(SessionKey(tenant, session_id)):
            record = StepRecord.from_bytes(entry.record)
            out.append(
                WindowEntry(
                    seq=entry.seq,
                    timestamp=record.timestamp,
                    z=record.z,
                    active=record.active,
                    tracks=tuple(o.track for o in record.entities),
                    decision=Decision.model_validate_json(entry.decision),
                )
            )
        return out

    async def rules(self, tenant: str | None = None) -> RuleSetInfo:
        """The rule set ``tenant``'s steps are decided on (its own, or the default); None: the default."""
        rule_sets = self.rule_sets
        return (rule_sets.default if tenant is None else rule_sets.of(tenant)).describe()

    async def reload_rules(self) -> RulesReloaded:
        """Read every rule file again (``rules_path`` and each of ``tenant_rules``) and put them in force if all
        of them are valid; the first that is not raises its :class:`RuleError` (or TooLarge) and the rules in
        force stay, every tenant's. Compiled off the event loop, swapped in one assignment: steps already
        deciding finish on the old rules, later ones use the new."""
        try:
            rule_sets = await asyncio.to_thread(RuleSets.load, self.settings)
        except GuardError as exc:
            self.metrics.rules_reloads.labels("rejected").inc()
            log.error(
                "rules not reloaded, the old ones (%s) stay: %s",
                ", ".join(sorted(self.rule_sets.versions)),
                exc.message,
            )
            raise
        previous, self.rule_sets = self.rule_sets, rule_sets
        self.metrics.rules_reloads.labels("reloaded").inc()
        before, after = previous.versions, rule_sets.versions
        for version in before - after:
            # 0 before the removal: with several workers the others read what this one's file last held.
            self.metrics.rules_info.labels(version).set(0)
            self.metrics.rules_info.remove(version)
        for version in after - before:
            self.metrics.rules_info.labels(version).set(1)
        old, new = previous.default.rules.version, rule_sets.default.rules.version
        if old != new:
            set_build_info(self.metrics.build_info, SERVER_VERSION, new, previous=old)
        log.info("rules reloaded from %s: version %s (was %s)", self.settings.rules_path, new, old)
        for tenant, logic in rule_sets.tenants.items():
            log.info(
                "tenant %r's rules reloaded from %s: version %s (was %s)",
                tenant,
                logic.rules.source,
                logic.rules.version,
                previous.of(tenant).rules.version,
            )
        return rule_sets.reloaded()

    async def ready(self) -> bool:
        """Always ready once built (its rules are loaded): without the store it still answers, degraded."""
        return True

    async def dependencies(self) -> dict[str, bool]:
        """The window store's backend and whether it answers now (none for the in-memory store)."""
        name = self.store.dependency
        return {} if name is None else {name: await self.store.ping()}

    async def close(self) -> None:
        await self.store.close()

    # --- internals -----------------------------------------------------------------------------------------
    def _decide(
        self, logic: SafetyLogic, step: Step, history: list[StepRecord], order: int | None
    ) -> tuple[Assessment, Decision]:
        started = time.perf_counter()
        association = self.tracker.associate(
            step.entities,
            step.timestamp,
            [(r.timestamp, r.entities) for r in history],
            new_id=lambda i: f"t{step.seq}.{i}",
            ego_speed=step.ego.speed,
            ego_yaw_rate=step.ego.yaw_rate,
            history_turns=[r.turn for r in history],
        )
        assessment = logic.assess(
            step,
            history,
            order=order,
            tracks=association.tracks,
            velocities=association.velocities,
            approaching=association.approaching_from_scale,
        )
        elapsed = time.perf_counter() - started
        self.metrics.logic_seconds.observe(elapsed)
        return assessment, conservative_decision(step, assessment, {"logic": round(elapsed * 1000.0, 3)})

    def _replay(self, entry: StoredStep, digest: str, step: Step) -> LogicResult:
        if entry.digest != digest:
            self.metrics.rejected.labels("seq_conflict").inc()
            raise Conflict(
                f"session {step.session_id!r}: seq {step.seq} was already used for a different step"
            )
        self.metrics.replays.inc()
        return LogicResult(Decision.model_validate_json(entry.decision), None, replayed=True, degraded=False)

    def _degraded(self, logic: SafetyLogic, step: Step, order: int | None) -> LogicResult:
        """The store is unreachable: decide without history (n=1) under the conservative policy."""
        self.metrics.degraded.inc()
        assessment, decision = self._decide(logic, step, [], 1)
        decision = decision.model_copy(update={"degraded": True})
        verdict = Verdict(step, decision, assessment.hard_allowed, assessment.soft_allowed)
        return LogicResult(decision, verdict, replayed=False, degraded=True)
