"""The safety-logic core: one step + its window -> predicates, Z_t, Zhat_t, and the violation check.

Pure and synchronous: no I/O, no clock. The logic-state service wraps it with the session window store and the
tracker; the gateway composes it with revision.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import orjson

from services.core import action_space
from services.core.actions import ParsedAction, Unparseable, parse_action
from services.core.domain import (
    ALL_ACTIONS_MASK,
    Action,
    ConstraintInfo,
    ConstraintState,
    FormulaInfo,
    RuleSetInfo,
    Step,
    ViolatedConstraint,
)
from services.core.errors import InvalidInput, RuleError, TooLarge
from services.core.version import SERVER_VERSION
from services.logic import features, rss
from services.logic import vocabulary as vocab
from services.logic.features import Observed
from services.logic.mln import CompiledMLN, Inference, Window
from services.logic.rules import RuleSet, allowed_actions, parse_rules
from services.logic.settings import LogicSettings

_STATIC = vocab.CUE_BIT["static"]
_COMMENT = re.compile(r"//|#")  # where a rule line's comment starts
_STATE_MEMO = 4096  # distinct Zhat_t states kept as response objects (see SafetyLogic.constraint_states)


@dataclass(frozen=True, slots=True)
class StepRecord:
    """What the window keeps of one step: grounded entities, environment bits, Z_t and the active Zhat_t."""

    seq: int
    timestamp: float
    env: int
    entities: tuple[Observed, ...]
    z: tuple[str, ...]
    active: tuple[str, ...]
    # Target-literal masks per entity, valid for the compiled rule set named by ``rules_id`` (a cache).
    masks: tuple[int, ...] | None = field(default=None, compare=False)
    rules_id: str = field(default="", compare=False)
    # The step as sent (JSON), kept so revision can show the model its last k observations.
    observation: str | None = field(default=None, compare=False)
    # (ego speed, yaw rate) when the step carried a yaw rate: how the ego turned over the interval that ended
    # here, for the tracker to relate this step's positions to the one before.
    turn: tuple[float, float] | None = None

    def to_bytes(self) -> bytes:
        return orjson.dumps(
            {
                "seq": self.seq,
                "ts": self.timestamp,
                "env": self.env,
                "e": [[o.track, o.region, o.cls, o.cues, o.x, o.y, o.ttc, o.box] for o in self.entities],
                "z": self.z,
                "a": self.active,
                "m": self.masks,
                "r": self.rules_id,
                "o": self.observation,
                **({"w": self.turn} if self.turn is not None else {}),
            }
        )

    @staticmethod
    def from_bytes(data: bytes) -> StepRecord:
        raw = orjson.loads(data)
        return StepRecord(
            seq=raw["seq"],
            timestamp=raw["ts"],
            env=raw["env"],
            entities=tuple(_observed(e) for e in raw["e"]),
            z=tuple(raw["z"]),
            active=tuple(raw["a"]),
            masks=tuple(raw["m"]) if raw.get("m") is not None else None,
            rules_id=raw.get("r", ""),
            observation=raw.get("o"),
            turn=(float(raw["w"][0]), float(raw["w"][1])) if raw.get("w") is not None else None,
        )


def _observed(raw: list[Any]) -> Observed:
    track, region, cls, cues, x, y, ttc, box = raw
    return Observed(
        str(track), int(region), int(cls), int(cues), x, y, ttc, tuple(box) if box is not None else None
    )


class Assessment:
    """The logic's verdict on one step's proposed action. Explanations and the state list are built on demand,
    so the hot path only pays for the check itself."""

    __slots__ = (
        "base",
        "record",
        "marginals",
        "active",
        "hard_allowed",
        "soft_allowed",
        "violated_indices",
        "inference",
        "explainer",
        "_logic",
        "_violated",
        "_state",
    )

    def __init__(
        self,
        logic: SafetyLogic,
        base: ParsedAction | Unparseable,
        record: StepRecord,
        inference: Inference,
        active: tuple[bool, ...],
        hard_allowed: int,
        soft_allowed: int,
        violated_indices: tuple[int, ...],
        explainer: features.PhysicsExplainer | None = None,
    ) -> None:
        self._logic = logic
        self.explainer = explainer  # the numbers behind this step's physics cues, for 'because'
        self.base = base
        self.record = record
        self.inference = inference
        self.marginals = inference.marginals
        self.active = active
        self.hard_allowed = hard_allowed  # actions every active hard constraint allows
        self.soft_allowed = soft_allowed  # actions every active soft constraint allows
        self.violated_indices = violated_indices
        self._violated: tuple[ViolatedConstraint, ...] | None = None
        self._state: tuple[ConstraintState, ...] | None = None

    @property
    def violation(self) -> bool:
        """δ_t: the base action breaks an active constraint (an unparseable action counts as a violation)."""
        return isinstance(self.base, Unparseable) or bool(self.violated_indices)

    @property
    def violated(self) -> tuple[ViolatedConstraint, ...]:
        if self._violated is None:
            self._violated = self._logic.explain(self.violated_indices, self.inference, self.explainer)
        return self._violated

    @property
    def state(self) -> tuple[ConstraintState, ...]:
        """Zhat_t: every constraint's marginal and whether it is active."""
        if self._state is None:
            self._state = self._logic.constraint_states(
                tuple(round(p, 6) for p in self.marginals), self.active
            )
        return self._state

    @property
    def rules_version(self) -> str:
        """The version of the rule set this step was assessed on."""
        return self._logic.rules.version

    @property
    def safe_mask(self) -> int:
        """The actions a final answer may take: all active hard constraints, and the soft ones where possible."""
        return action_space.safe_mask(self.hard_allowed, self.soft_allowed)


class SafetyLogic:
    """Predicates -> Z_t (Horn rules) -> Zhat_t (nMLN over the window) -> δ_t, for one rule set."""

    def __init__(self, rules: RuleSet, settings: LogicSettings | None = None) -> None:
        self.settings = settings or LogicSettings()
        self.rules = rules
        self.mln = CompiledMLN(rules, max_component_atoms=self.settings.max_component_atoms)
        self.thresholds = features.CueThresholds.from_settings(self.settings)
        self.physics = features.Physics.from_settings(self.settings)
        self._physics_at: dict[float, features.Physics] = {}  # per horizon (steps of a session repeat it)
        self._states: dict[tuple[tuple[float, ...], tuple[bool, ...]], tuple[ConstraintState, ...]] = {}
        self._z_ids: dict[tuple[str, ...], frozenset[int]] = {}  # Z_t names of a stored step -> indices
        self._decls = rules.constraints
        self._activation = tuple(
            c.threshold if c.threshold is not None else self.settings.activation_threshold
            for c in self._decls
        )

    @classmethod
    def from_settings(cls, settings: LogicSettings) -> SafetyLogic:
        return cls.from_file(settings.rules_path, settings)

    @classmethod
    def from_file(cls, path: Path, settings: LogicSettings) -> SafetyLogic:
        """The logic over the rule file at ``path``: read, parsed, validated and compiled as a server does
        at start, on a reload and for ``guardad rules check`` (so all three give the same errors)."""
        return cls(load_rules(path, settings), settings)

    def describe(self) -> RuleSetInfo:
        """The rule set as the API lists it: constraints with their allowed actions, formulas with weights."""
        rules = self.rules
        return RuleSetInfo(
            version=rules.version,
            source=rules.source,
            server_version=SERVER_VERSION,
            constraints=tuple(
                ConstraintInfo(
                    name=c.name,
                    hard=c.hard,
                    threshold=threshold,
                    allowed=tuple(f"{a.lateral}/{a.longitudinal}" for a in allowed_actions(c.allowed_mask)),
                    reason=c.reason,
                    line=c.line,
                )
                for c, threshold in zip(self._decls, self._activation, strict=True)
            ),
            formulas=tuple(
                FormulaInfo(
                    text=_COMMENT.split(f.text, maxsplit=1)[0].strip(),
                    weight=None if f.hard else f.weight,
                    line=f.line,
                )
                for f in rules.formulas
            ),
        )

    @property
    def constraint_names(self) -> tuple[str, ...]:
        return self.mln.constraint_names

    def constraint_states(
        self, probabilities: tuple[float, ...], active: tuple[bool, ...]
    ) -> tuple[ConstraintState, ...]:
        """Zhat_t as response objects. Scenes repeat from step to step, and so do their states: the (frozen)
        objects are memoised, a bounded number, since building them is a measured share of a decision."""
        key = (probabilities, active)
        states = self._states.get(key)
        if states is None:
            if len(self._states) >= _STATE_MEMO:
                self._states.clear()
            states = self._states[key] = tuple(
                ConstraintState.model_construct(constraint=name, probability=p, active=on)
                for name, p, on in zip(self.constraint_names, probabilities, active, strict=True)
            )
        return states

    def assess(
        self,
        step: Step,
        history: Sequence[StepRecord] = (),
        *,
        order: int | None = None,
        tracks: Sequence[str] | None = None,
        velocities: Sequence[tuple[float, float] | None] | None = None,
        approaching: Sequence[bool | None] | None = None,
    ) -> Assessment:
        """Evaluate one step. ``history`` holds earlier steps of the session, oldest first; ``order`` (n)
        defaults to the settings'; ``tracks`` gives stable ids (from a tracker) in entity order, and
        ``velocities`` motion estimates for entities that carry none, ``approaching`` image-space cues
        (box growth) for entities without a position."""
        n = self.settings.order if order is None else order
        if len(step.entities) > self.settings.max_entities:
            raise TooLarge(
                f"{len(step.entities)} entities in one step; the limit is {self.settings.max_entities}"
            )
        past = list(history[-(n - 1) :]) if n > 1 else []
        record, masks, explainer = self._ground(
            step, history[-1] if history else None, tracks, velocities, approaching
        )
        fired, firings, counts = self.mln.current_z(record.env, masks)
        window = Window(
            envs=(record.env, *(r.env for r in reversed(past))),
            zs=(frozenset(fired), *(self._z_indices(r) for r in reversed(past))),
            entities=(masks, *(self._masks(r) for r in reversed(past))),
        )
        inference = self.mln.infer(window, counts, firings)
        active = tuple(p >= thr for p, thr in zip(inference.marginals, self._activation, strict=True))
        hard_allowed = soft_allowed = ALL_ACTIONS_MASK
        for decl, on in zip(self._decls, active, strict=True):
            if on:
                if decl.hard:
                    hard_allowed &= decl.allowed_mask
                else:
                    soft_allowed &= decl.allowed_mask
        base = parse_action(step.action)
        record = StepRecord(
            record.seq,
            record.timestamp,
            record.env,
            record.entities,
            tuple(self.constraint_names[i] for i in sorted(fired)),
            tuple(name for name, on in zip(self.constraint_names, active, strict=True) if on),
            tuple(masks.values()),
            self.mln.rules_id,
            turn=record.turn,
        )
        if isinstance(base, ParsedAction):
            hits = self._breaking(base.action, active)
        else:
            hits = tuple(i for i, on in enumerate(active) if on)
        return Assessment(self, base, record, inference, active, hard_allowed, soft_allowed, hits, explainer)

    def _breaking(self, action: Action, active: tuple[bool, ...]) -> tuple[int, ...]:
        bit = 1 << action.index
        return tuple(
            i
            for i, (decl, on) in enumerate(zip(self._decls, active, strict=True))
            if on and not decl.allowed_mask & bit
        )

    def allowed_masks(self, active: Sequence[str]) -> tuple[int, int]:
        """(hard, soft) allowed-action masks of the named active constraints (e.g. from a stored step)."""
        hard = soft = ALL_ACTIONS_MASK
        for name in active:
            if name not in self.mln.index:
                continue  # a constraint of an older rule set
            decl = self.rules.constraint(name)
            if decl.hard:
                hard &= decl.allowed_mask
            else:
                soft &= decl.allowed_mask
        return hard, soft

    def violations(self, action: Action, assessment: Assessment) -> tuple[ViolatedConstraint, ...]:
        """The active constraints that ``action`` breaks, with their reasons. Used again on revised actions."""
        return self.explain(
            self._breaking(action, assessment.active), assessment.inference, assessment.explainer
        )

    def explain(
        self,
        indices: Sequence[int],
        inference: Inference,
        explainer: features.PhysicsExplainer | None = None,
    ) -> tuple[ViolatedConstraint, ...]:
        """Violated-constraint entries with their reasons and the ground atoms that put them in force; an
        entity of this step with physics cues adds their numbers (gap, RSS minimum, horizon) from
        ``explainer``."""
        details: dict[str, str | None] = {}
        out = []
        for i in indices:
            decl = self._decls[i]
            because: list[str] = []
            seen: set[str] = set()
            for fi, track, lag in inference.support[i]:
                text = self.mln.explain(fi, track, lag)
                if lag == 0 and track is not None and explainer is not None:
                    if track not in details:
                        details[track] = explainer.detail(track)
                    if details[track]:
                        text = f"{text}: {details[track]}"
                if text not in seen:
                    seen.add(text)
                    because.append(text)
            out.append(
                ViolatedConstraint(
                    constraint=decl.name,
                    probability=round(inference.marginals[i], 6),
                    hard=decl.hard,
                    reason=decl.reason,
                    because=tuple(because[:16]),
                )
            )
        return tuple(out)

    # --- grounding of one step -----------------------------------------------------------------------------
    def _ground(
        self,
        step: Step,
        previous: StepRecord | None,
        tracks: Sequence[str] | None,
        velocities: Sequence[tuple[float, float] | None] | None,
        approaching: Sequence[bool | None] | None,
    ) -> tuple[StepRecord, dict[str, int], features.PhysicsExplainer | None]:
        subset = self.settings.predicate_subset
        env = features.environment_bits(step.environment, step.ego, self.thresholds)
        if subset == "participants":
            env = 0
        entities: list[Observed] = []
        explainer: features.PhysicsExplainer | None = None
        motions: list[rss.Relative | None] = []
        previous_cues: list[int] = []
        physics = self.settings.physics
        if subset != "ego_static":
            prev = {o.track: o for o in previous.entities} if previous is not None else {}
            dt = step.timestamp - previous.timestamp if previous is not None else 0.0
            for i, entity in enumerate(step.entities):
                track = tracks[i] if tracks is not None else (entity.id or f"_{step.seq}_{i}")
                velocity = velocities[i] if velocities is not None else None
                if velocity is None and entity.velocity is None and entity.position is not None:
                    velocity = features.finite_difference_velocity(prev, track, entity.position, dt)
                before = prev.get(track)
                # Hysteresis on standing: a track that stood a step ago stands until it clearly moves (white
                # noise on a parked car's velocity crosses the static threshold now and then).
                standing = self.thresholds.static
                if before is not None and before.cues & _STATIC:
                    standing = max(standing, self.settings.static_release_mps)
                # With the physics cues, the entity's motion along the path comes with it (one projection for both).
                moving = standing if physics else None
                observed, motion = features.observe_with_motion(
                    entity, track, step.ego, self.thresholds, velocity, standing, moving
                )
                if physics:
                    motions.append(motion)
                previous_cues.append(before.cues if before is not None else 0)
                if approaching is not None and approaching[i] and entity.position is None:
                    observed = features.with_cue(observed, "approaching")
                entities.append(observed)
        if subset != "ego_static" and physics:
            entities, explainer = features.with_physics(
                entities,
                motions,
                previous_cues,
                step.ego.speed,
                self._physics(self.horizon(step, previous)),
                self.thresholds,
                committed=bool(step.ego.in_junction)
                and (step.ego.speed or 0.0) >= self.settings.ego_stopped_mps,
                route=step.ego.path is not None,
            )
        masks = {o.track: self.mln.literal_mask(o) for o in entities}
        if len(masks) != len(entities):
            raise InvalidInput("entity ids must be unique within a step")
        turn = (step.ego.speed or 0.0, step.ego.yaw_rate) if step.ego.yaw_rate is not None else None
        record = StepRecord(step.seq, step.timestamp, env, tuple(entities), (), (), turn=turn)
        return record, masks, explainer

    def horizon(self, step: Step, previous: StepRecord | None) -> float:
        """How long this step's decision holds: ``ego.horizon_s``, else the interval since the previous step
        (at most max_horizon_s), else default_horizon_s."""
        if step.ego.horizon_s is not None:
            return step.ego.horizon_s
        if previous is not None:
            dt = step.timestamp - previous.timestamp
            if dt > 0.0:
                return min(dt, self.settings.max_horizon_s)
        return self.settings.default_horizon_s

    def _physics(self, horizon: float) -> features.Physics:
        key = round(horizon, 3)
        physics = self._physics_at.get(key)
        if physics is None:
            if len(self._physics_at) >= 256:
                self._physics_at.clear()
            physics = self._physics_at[key] = replace(self.physics, horizon_s=key)
        return physics

    def _masks(self, record: StepRecord) -> dict[str, int]:
        if record.masks is not None and record.rules_id == self.mln.rules_id:
            return {o.track: m for o, m in zip(record.entities, record.masks, strict=True)}
        return {o.track: self.mln.literal_mask(o) for o in record.entities}

    def _z_indices(self, record: StepRecord) -> frozenset[int]:
        ids = self._z_ids.get(record.z)
        if ids is None:
            index = self.mln.index
            ids = frozenset(index[name] for name in record.z if name in index)
            if len(self._z_ids) >= _STATE_MEMO:
                self._z_ids.clear()
            self._z_ids[record.z] = ids
        return ids


def load_rules(path: Path, settings: LogicSettings | None = None) -> RuleSet:
    """Read and parse a rule file, enforcing the configured size limits."""
    settings = settings or LogicSettings()
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise RuleError(
            f"cannot read the rule file: {exc.strerror}", source=str(path), line=0, col=0
        ) from exc
    if size > settings.max_rules_bytes:
        raise TooLarge(f"{path}: {size} bytes; the rule file limit is {settings.max_rules_bytes}")
    try:
        # Bytes, not read_text: its newline translation would make the version differ from the file's hash.
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise RuleError(
            f"cannot read the rule file: {exc.strerror}", source=str(path), line=0, col=0
        ) from exc
    except UnicodeDecodeError as exc:
        raise RuleError("the rule file is not UTF-8", source=str(path), line=0, col=exc.start) from exc
    return parse_rules(text, source=str(path), max_formulas=settings.max_formulas)
