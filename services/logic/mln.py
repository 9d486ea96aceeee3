"""The n-th order Markov logic network: grounding over the window, and exact inference of Zhat_t.

Query atoms are Zhat(c), one per constraint c. Each (variable-expanded) formula k with weight w_k contributes
w_k * f_k, where f_k counts its groundings (entity x lag) whose evidence part holds and whose query part is
satisfied: p(Zhat | window) ∝ exp(Σ_k w_k f_k). Formulas over one query atom add to that atom's unary
potential; formulas over several atoms (couplings) link atoms into components. Components are fixed by the rule
set, so each is compiled once into an assignment matrix; inference enumerates every assignment of a component
(vectorised) and normalises: exact marginals and the MAP state. Hard formulas (infinite weight) rule out the
assignments that violate them; validation guarantees that the all-active assignment never does.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from services.core.errors import RuleError
from services.logic import vocabulary as vocab
from services.logic.features import Observed
from services.logic.rules import Formula, PredicateLit, QueryLit, RuleSet, ZLit

ANY = -1  # lag wildcard: any earlier step of the window


@dataclass(frozen=True, slots=True)
class _EnvLit:
    lag: int
    bit: int
    negated: bool


@dataclass(frozen=True, slots=True)
class _ZLit:
    lag: int
    constraint: int
    negated: bool


@dataclass(frozen=True, slots=True)
class _TargetLit:
    lag: int
    literal: int  # index into CompiledMLN.target_literals; -1 for Seen
    negated: bool


@dataclass(frozen=True, slots=True)
class CompiledFormula:
    index: int
    source: Formula
    weight: float
    hard: bool
    atoms: tuple[int, ...]  # query atoms (constraint indices), body ones first, then the head
    table: tuple[bool, ...]  # satisfaction of the query part, per local assignment (bit i = atoms[i])
    env: tuple[_EnvLit, ...]
    zs: tuple[_ZLit, ...]
    targets: tuple[_TargetLit, ...]
    any_lag: bool
    max_lag: int  # largest fixed lag used
    horn_head: int | None  # constraint that this Horn rule puts into Z_t
    horn_pos: int = 0  # Horn rules: target-literal bits that must hold on one current entity
    horn_neg: int = 0
    # Display form of each literal, for explanations.
    labels: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class Window:
    """The steps the logic sees: ``steps[0]`` is now, ``steps[j]`` is j steps ago."""

    envs: tuple[int, ...]
    zs: tuple[frozenset[int], ...]
    entities: tuple[dict[str, int], ...]  # per step: track -> target-literal mask


@dataclass(slots=True)
class Inference:
    marginals: list[float]
    map_state: list[bool]
    # Per constraint: ground formulas that pushed it towards active (formula index, track, lag), in order.
    support: list[list[tuple[int, str | None, int]]] = field(default_factory=list)


@dataclass(slots=True)
class _Component:
    atoms: tuple[int, ...]
    assignments: npt.NDArray[np.float64]  # (2^m, m) of 0/1
    formulas: list[tuple[int, npt.NDArray[np.float64], npt.NDArray[np.bool_]]]  # formula, row sat, row unsat
    # (unary potentials, clamps, ground counts) -> (marginals, MAP) of the atoms: the enumeration's result
    # depends on nothing else, and scenes repeat from step to step (bounded, cleared when full).
    memo: dict[
        tuple[tuple[float, ...], tuple[bool, ...], tuple[int, ...]],
        tuple[tuple[float, ...], tuple[bool, ...]],
    ] = field(default_factory=dict)


class CompiledMLN:
    """A rule set compiled for fast grounding and exact inference."""

    def __init__(self, rules: RuleSet, *, max_component_atoms: int = 14) -> None:
        self.rules = rules
        self.constraint_names = tuple(c.name for c in rules.constraints)
        self.index = {name: i for i, name in enumerate(self.constraint_names)}
        self.target_literals: list[vocab.TargetPredicate] = []
        self._literal_ids: dict[str, int] = {}
        self.formulas: list[CompiledFormula] = []
        for formula in rules.formulas:
            for expanded in self._expand(formula):
                self.formulas.append(self._compile(len(self.formulas), formula, expanded))
        # Names the literal numbering, so masks cached in stored steps are reused only by the same rules.
        self.rules_id = hashlib.blake2b(
            repr((self.constraint_names, [p.name for p in self.target_literals])).encode(), digest_size=8
        ).hexdigest()
        self.horn = [f for f in self.formulas if f.horn_head is not None]
        self.unary = [f for f in self.formulas if len(f.atoms) == 1 and f.horn_head is None]
        self.coupled = [f for f in self.formulas if len(f.atoms) > 1]
        self.priors = [f for f in self.unary if not (f.env or f.zs or f.targets)]
        self.evidential = [f for f in self.unary if f.env or f.zs or f.targets]
        self.components = self._components(max_component_atoms)
        self.in_component = {a for comp in self.components for a in comp.atoms}
        self._mask_cache: dict[tuple[int, int, int], int] = {}
        self._literals_by_kind: dict[tuple[int, int], tuple[tuple[int, int], ...]] = {}
        # Horn rules with target literals (position in self.horn) that an entity's literal mask satisfies, per
        # mask: the same masks recur from step to step, and a rule set has tens of Horn rules to test on each.
        self._horn_targeted = [(k, f.horn_pos, f.horn_neg) for k, f in enumerate(self.horn) if f.targets]
        self._horn_by_mask: dict[int, tuple[int, ...]] = {}
        self.needs_history = any(f.zs or f.any_lag or f.max_lag > 0 for f in self.formulas)

    # --- compilation ---------------------------------------------------------------------------------------
    def _expand(self, formula: Formula) -> list[dict[str, str]]:
        refs = [lit.constraint for lit in (*formula.body, formula.head) if isinstance(lit, ZLit | QueryLit)]
        variables = {r for r in refs if r not in self.index}
        if not variables:
            return [{}]
        (var,) = variables
        return [{var: name} for name in self.constraint_names]

    def _literal_id(self, name: str) -> int:
        key = name.lower()
        if key not in self._literal_ids:
            pred = vocab.target_predicate(key)
            assert pred is not None
            self._literal_ids[key] = len(self.target_literals)
            self.target_literals.append(pred)
        return self._literal_ids[key]

    def _compile(self, index: int, f: Formula, binding: dict[str, str]) -> CompiledFormula:
        atoms: list[int] = []
        body_query: list[tuple[int, bool]] = []
        env: list[_EnvLit] = []
        zs: list[_ZLit] = []
        targets: list[_TargetLit] = []
        labels: list[str] = []
        any_lag = False
        max_lag = 0
        for lit in f.body:
            neg = "!" if lit.negated else ""
            if isinstance(lit, QueryLit):
                c = self.index[binding.get(lit.constraint, lit.constraint)]
                if c not in atoms:
                    atoms.append(c)
                body_query.append((c, lit.negated))
                labels.append(f"{neg}Zhat({self.constraint_names[c]})")
            elif isinstance(lit, ZLit):
                c = self.index[binding.get(lit.constraint, lit.constraint)]
                zs.append(_ZLit(-lit.lag, c, lit.negated))
                max_lag = max(max_lag, -lit.lag)
                labels.append(f"{neg}Z@{lit.lag}({self.constraint_names[c]})")
            else:
                lag = ANY if lit.lag == "*" else -int(lit.lag)
                any_lag = any_lag or lag == ANY
                max_lag = max(max_lag, lag)
                if lit.kind == "env":
                    bit = vocab.env_predicate_bit(lit.name)
                    assert bit is not None
                    env.append(_EnvLit(lag, bit, lit.negated))
                elif lit.kind == "seen":
                    targets.append(_TargetLit(lag, -1, lit.negated))
                else:
                    targets.append(_TargetLit(lag, self._literal_id(lit.name), lit.negated))
                labels.append(f"{neg}{lit.name}" + ("" if lit.lag == 0 else f"@{lit.lag}"))
        head_atom: int | None = None
        head_negated = False
        if f.head is not None:
            head_atom = self.index[binding.get(f.head.constraint, f.head.constraint)]
            head_negated = f.head.negated
            if head_atom not in atoms:
                atoms.append(head_atom)
        table: list[bool] = []
        for assignment in range(1 << len(atoms)):
            value = {a: bool(assignment >> i & 1) for i, a in enumerate(atoms)}
            if f.head is None:
                (c, negated) = body_query[0]
                table.append(value[c] != negated)
            else:
                body = all(value[c] != negated for c, negated in body_query)
                assert head_atom is not None
                table.append((not body) or (value[head_atom] != head_negated))
        targets.sort(key=lambda t: t.negated)  # a positive literal first: it names the entity
        horn_head = head_atom if f.is_horn and f.weight > 0 else None
        pos = neg_mask = 0
        if horn_head is not None:
            for t in targets:
                if t.literal < 0:
                    continue  # Seen holds for every current entity
                if t.negated:
                    neg_mask |= 1 << t.literal
                else:
                    pos |= 1 << t.literal
        return CompiledFormula(
            index=index,
            source=f,
            weight=f.weight,
            hard=f.hard,
            atoms=tuple(atoms),
            table=tuple(table),
            env=tuple(env),
            zs=tuple(zs),
            targets=tuple(targets),
            any_lag=any_lag,
            max_lag=max_lag,
            horn_head=horn_head,
            horn_pos=pos,
            horn_neg=neg_mask,
            labels=tuple(labels),
        )

    def _components(self, max_atoms: int) -> list[_Component]:
        parent = list(range(len(self.constraint_names)))

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        for f in self.coupled:
            for a in f.atoms[1:]:
                parent[find(a)] = find(f.atoms[0])
        groups: dict[int, list[int]] = {}
        for f in self.coupled:
            for a in f.atoms:
                groups.setdefault(find(a), [])
        for a in range(len(parent)):
            if find(a) in groups:
                groups[find(a)].append(a)
        components = []
        for atoms in groups.values():
            if len(atoms) > max_atoms:
                names = ", ".join(self.constraint_names[a] for a in atoms)
                raise RuleError(
                    f"couplings link {len(atoms)} constraints ({names}); at most {max_atoms} can be inferred "
                    "exactly (raise GUARDAD_LOGIC_MAX_COMPONENT_ATOMS or split the couplings)",
                    source=self.rules.source,
                    line=1,
                    col=1,
                )
            m = len(atoms)
            rows = np.array([[(r >> i) & 1 for i in range(m)] for r in range(1 << m)], dtype=np.float64)
            comp = _Component(tuple(atoms), rows, [])
            for f in self.coupled:
                if find(f.atoms[0]) != find(atoms[0]):
                    continue
                local = [atoms.index(a) for a in f.atoms]
                sat = np.array(
                    [f.table[sum(int(rows[r, j]) << i for i, j in enumerate(local))] for r in range(1 << m)],
                    dtype=np.float64,
                )
                comp.formulas.append((f.index, sat, sat == 0.0))
            components.append(comp)
        return components

    # --- grounding -----------------------------------------------------------------------------------------
    def literal_mask(self, observed: Observed) -> int:
        """Bits of the target literals (of this rule set) that hold for an entity at one step. Memoised."""
        sig = observed.signature
        mask = self._mask_cache.get(sig)
        if mask is None:
            region, cls, cues = sig
            literals = self._literals_by_kind.get((region, cls))
            if literals is None:
                # The literals whose region and class fit this kind of entity: (cue bit, literal bit).
                literals = self._literals_by_kind[(region, cls)] = tuple(
                    (pred.cue_bit, 1 << i)
                    for i, pred in enumerate(self.target_literals)
                    if pred.holds(region, cls, pred.cue_bit)
                )
            mask = 0
            for cue_bit, bit in literals:
                if cues & cue_bit:
                    mask |= bit
            if len(self._mask_cache) < 65_536:
                self._mask_cache[sig] = mask
        return mask

    def current_z(
        self, env_bits: int, entities: dict[str, int]
    ) -> tuple[set[int], list[tuple[int, str | None]], dict[int, int]]:
        """Z_t by Horn rule instantiation: fired constraints, firings (formula, entity), grounding counts."""
        fired: set[int] = set()
        firings: list[tuple[int, str | None]] = []
        counts: dict[int, int] = {}
        by_mask: dict[int, list[str]] = {}
        for track, mask in entities.items():
            by_mask.setdefault(mask, []).append(track)
        # The entities' distinct masks that satisfy each Horn rule's target literals, in the masks' order.
        matches: dict[int, list[list[str]]] = {}
        cache = self._horn_by_mask
        for mask, tracks in by_mask.items():
            rules = cache.get(mask)
            if rules is None:
                rules = tuple(
                    k for k, pos, neg in self._horn_targeted if mask & pos == pos and not mask & neg
                )
                if len(cache) < 65_536:
                    cache[mask] = rules
            for k in rules:
                hit = matches.get(k)
                if hit is None:
                    matches[k] = [tracks]
                else:
                    hit.append(tracks)
        for k, f in enumerate(self.horn):
            if not f.targets:
                if not _env_holds(f.env, 0, env_bits):
                    continue
                count = 1
                firings.append((f.index, None))
            else:
                groups = matches.get(k)
                if groups is None or not _env_holds(f.env, 0, env_bits):
                    continue
                count = 0
                fi = f.index
                for tracks in groups:
                    count += len(tracks)
                    firings.extend([(fi, t) for t in tracks])
            counts[f.index] = count
            assert f.horn_head is not None
            fired.add(f.horn_head)
        return fired, firings, counts

    def _ground_count(self, f: CompiledFormula, w: Window) -> list[tuple[str | None, int]]:
        """Groundings (track, lag) of a formula's evidence part that hold in the window."""
        envs, zs, ents = w.envs, w.zs, w.entities
        depth = len(envs)
        if f.max_lag >= depth:
            return []
        out: list[tuple[str | None, int]] = []
        for tau in range(1, depth) if f.any_lag else (0,):
            ok = True
            for e in f.env:
                if bool(envs[tau if e.lag == ANY else e.lag] & e.bit) == e.negated:
                    ok = False
                    break
            if not ok:
                continue
            for z in f.zs:
                if (z.constraint in zs[z.lag]) == z.negated:
                    ok = False
                    break
            if not ok:
                continue
            if not f.targets:
                out.append((None, tau))
                continue
            first = f.targets[0]  # compiled so that the first target literal is a positive one
            first_bit = 0 if first.literal < 0 else 1 << first.literal
            for track, mask in ents[tau if first.lag == ANY else first.lag].items():
                if first_bit and not mask & first_bit:
                    continue
                for t in f.targets[1:]:
                    other = ents[tau if t.lag == ANY else t.lag].get(track)
                    holds = other is not None and (t.literal < 0 or bool(other >> t.literal & 1))
                    if holds == t.negated:
                        break
                else:
                    out.append((track, tau))
        return out

    # --- inference -----------------------------------------------------------------------------------------
    def infer(
        self,
        window: Window,
        horn_counts: dict[int, int],
        horn_firings: list[tuple[int, str | None]],
    ) -> Inference:
        n = len(self.constraint_names)
        unary = [0.0] * n
        clamp = [False] * n
        support: list[list[tuple[int, str | None, int]]] = [[] for _ in range(n)]
        for fi, track in horn_firings:
            f = self.formulas[fi]
            assert f.horn_head is not None
            support[f.horn_head].append((fi, track, 0))
        for fi, count in horn_counts.items():
            f = self.formulas[fi]
            assert f.horn_head is not None
            if f.hard:
                clamp[f.horn_head] = True
            else:
                unary[f.horn_head] += f.weight * count
        for f in self.priors:
            t0, t1 = f.table
            if f.hard and t1 and not t0:
                clamp[f.atoms[0]] = True
            elif not f.hard:
                unary[f.atoms[0]] += f.weight * (int(t1) - int(t0))
        for f in self.evidential:
            groundings = self._ground_count(f, window)
            if not groundings:
                continue
            t0, t1 = f.table
            a = f.atoms[0]
            if f.hard:
                if t1 and not t0:
                    clamp[a] = True
                    support[a].extend([(f.index, tr, lag) for tr, lag in groundings])
                continue
            delta = f.weight * len(groundings) * (int(t1) - int(t0))
            unary[a] += delta
            if delta > 0:
                support[a].extend([(f.index, tr, lag) for tr, lag in groundings])
        marginals = [0.0] * n
        map_state = [False] * n
        for a in range(n):
            if a in self.in_component:
                continue
            if clamp[a]:
                marginals[a], map_state[a] = 1.0, True
            else:
                marginals[a] = _sigmoid(unary[a])
                map_state[a] = unary[a] > 0.0
        for comp in self.components:
            self._infer_component(comp, window, unary, clamp, marginals, map_state, support)
        return Inference(marginals, map_state, support)

    def _infer_component(
        self,
        comp: _Component,
        window: Window,
        unary: list[float],
        clamp: list[bool],
        marginals: list[float],
        map_state: list[bool],
        support: list[list[tuple[int, str | None, int]]],
    ) -> None:
        counts = []
        for fi, _, _ in comp.formulas:
            f = self.formulas[fi]
            groundings = self._ground_count(f, window)
            counts.append(len(groundings))
            if groundings and f.weight > 0 and f.source.head is not None and not f.source.head.negated:
                support[f.atoms[-1]].extend([(fi, tr, lag) for tr, lag in groundings])
        key = (
            tuple(unary[a] for a in comp.atoms),
            tuple(clamp[a] for a in comp.atoms),
            tuple(counts),
        )
        result = comp.memo.get(key)
        if result is None:
            result = self._enumerate(comp, key[0], key[1], counts)
            if len(comp.memo) >= _COMPONENT_MEMO:
                comp.memo.clear()
            comp.memo[key] = result
        for a, p, on in zip(comp.atoms, result[0], result[1], strict=True):
            marginals[a] = p
            map_state[a] = on

    def _enumerate(
        self, comp: _Component, unary: tuple[float, ...], clamp: tuple[bool, ...], counts: list[int]
    ) -> tuple[tuple[float, ...], tuple[bool, ...]]:
        """Exact marginals and MAP state of one component, by enumerating its 2^m assignments."""
        rows = comp.assignments
        scores = rows @ np.array(unary, dtype=np.float64)
        feasible = np.ones(rows.shape[0], dtype=bool)
        for j, clamped in enumerate(clamp):
            if clamped:
                feasible &= rows[:, j] == 1.0
        for (fi, sat, unsat), count in zip(comp.formulas, counts, strict=True):
            if not count:
                continue
            f = self.formulas[fi]
            if f.hard:
                feasible &= ~unsat
            else:
                scores = scores + f.weight * count * sat
        scores = np.where(feasible, scores, -np.inf)
        top = float(scores.max())
        probs = np.exp(scores - top)
        probs /= probs.sum()
        best = int(np.argmax(scores))
        comp_marginals = probs @ rows
        return (
            tuple(float(p) for p in comp_marginals),
            tuple(bool(rows[best, j]) for j in range(len(comp.atoms))),
        )

    def explain(self, fi: int, track: str | None, lag: int) -> str:
        """A ground formula's evidence as text, e.g. ``Front_Vru_Crossing@-2(ped_1) ^ !Seen(ped_1)``."""
        f = self.formulas[fi]
        parts = []
        for label, lit in zip(f.labels, f.source.body, strict=True):
            if isinstance(lit, QueryLit):
                continue
            text = label
            if isinstance(lit, PredicateLit) and lit.lag == "*":
                text = label.replace("@*", f"@-{lag}")
            if isinstance(lit, PredicateLit) and lit.kind in ("target", "seen") and track is not None:
                text = f"{text}({track})"
            parts.append(text)
        return " ^ ".join(parts) if parts else f.source.text


_COMPONENT_MEMO = 4096  # memoised enumerations per coupled component


def _env_holds(lits: Sequence[_EnvLit], lag: int, bits: int) -> bool:
    for e in lits:
        if bool(bits & e.bit) == e.negated:
            return False
    return True


def _sigmoid(u: float) -> float:
    if u >= 0:
        return 1.0 / (1.0 + math.exp(-u))
    z = math.exp(u)
    return z / (1.0 + z)
