"""The rule language: a small, line-oriented syntax close to Alchemy/pracmln ``.mln`` files.

One item per line; ``//`` or ``#`` start a comment::

    // constraint NAME hard|soft [THRESHOLD] : ALLOWED-ACTIONS "reason shown to people and models"
    constraint stop_for_red hard : Stop v Decelerate "Red light detected."

    // Horn rules (current step only) define Z_t. A hard rule has no weight and ends with '.'.
    Solid_Red_Light => stop_for_red.
    1.5  Front_Vehicle_Near ^ Front_Vehicle_Approaching => keep_distance

    // Temporal rules over the window refine Z_t into Zhat_t (the n-th order Markov logic network).
    2.0  Z@-1(z) => Zhat(z)                         // persistence; z ranges over every constraint
    3.0  Front_Vru_Crossing@* ^ !Seen => yield_to_vru  // a crossing VRU that has left view
    -1.5 Zhat(z)                                     // prior: a constraint is off unless evidence says so
    Zhat(stop_for_red) => Zhat(no_lane_change_left).  // hard coupling between query atoms

Literals: ``Pred`` or ``Pred@-k`` (k steps ago; ``@*`` any earlier step of the window), ``Z@-k(c)`` (constraint c
was in Z at that step), ``Zhat(c)`` (query atom: c is in force now); ``!`` negates. A head may be a bare constraint
name (same as ``Zhat(name)``). Allowed-action expressions use action predicates with ``!``, ``^`` (and), ``v`` or
``|`` (or) and parentheses. Errors are reported as ``file:line:col: message``.
"""

from __future__ import annotations

import difflib
import hashlib
import math
import re
from dataclasses import dataclass, field
from typing import Literal

from services.core.domain import ACTION_COUNT, ALL_ACTIONS_MASK, Action
from services.core.errors import RuleError
from services.logic import vocabulary as vocab

AnyLag = Literal["*"]
Lag = int | AnyLag


@dataclass(frozen=True, slots=True)
class ConstraintDecl:
    """A named restriction on the ego action."""

    name: str
    hard: bool
    threshold: float | None  # activation threshold; None means the global one
    allowed_mask: int  # bitmask over the 5 x 4 action grid
    reason: str
    line: int


@dataclass(frozen=True, slots=True)
class PredicateLit:
    """An environment, target or ``Seen`` predicate at a lag (0 = now)."""

    name: str
    kind: Literal["env", "target", "seen"]
    negated: bool
    lag: Lag
    col: int


@dataclass(frozen=True, slots=True)
class ZLit:
    """Evidence: constraint ``constraint`` (or variable) was in Z at ``lag``."""

    constraint: str
    negated: bool
    lag: int
    col: int


@dataclass(frozen=True, slots=True)
class QueryLit:
    """A query atom Zhat(c) (or its negation)."""

    constraint: str
    negated: bool
    col: int


LiteralT = PredicateLit | ZLit | QueryLit


@dataclass(frozen=True, slots=True)
class Formula:
    weight: float  # math.inf for hard formulas
    body: tuple[LiteralT, ...]
    head: QueryLit | None
    line: int
    text: str

    @property
    def hard(self) -> bool:
        return math.isinf(self.weight)

    @property
    def is_horn(self) -> bool:
        """A Horn rule: current-step predicates only, a positive constraint head. These define Z_t."""
        return (
            self.head is not None
            and not self.head.negated
            and bool(self.body)
            and all(isinstance(lit, PredicateLit) and lit.lag == 0 for lit in self.body)
        )


@dataclass(frozen=True, slots=True)
class RuleSet:
    constraints: tuple[ConstraintDecl, ...]
    formulas: tuple[Formula, ...]
    source: str = "<rules>"
    version: str = ""  # content hash of the text the rules were parsed from (see parse_rules)
    _by_name: dict[str, ConstraintDecl] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        self._by_name.update({c.name: c for c in self.constraints})

    def constraint(self, name: str) -> ConstraintDecl:
        return self._by_name[name]

    @property
    def max_lag(self) -> int:
        """How many past steps the formulas look at (``@*`` counts as unbounded, i.e. the whole window)."""
        lags = [0]
        for f in self.formulas:
            for lit in f.body:
                if isinstance(lit, PredicateLit | ZLit):
                    lags.append(10**6 if lit.lag == "*" else -int(lit.lag))
        return max(lags)


_TOKEN = re.compile(
    r"""
    (?P<ws>[ \t\r]+)
  | (?P<comment>(//|\#).*)
  | (?P<string>"(?:[^"\\]|\\.)*")
  | (?P<number>[+-]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?|[+-]?inf\b)
  | (?P<arrow>=>)
  | (?P<ident>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<op>[\^!@()*:.|])
    """,
    re.VERBOSE,
)


@dataclass(frozen=True, slots=True)
class _Tok:
    kind: str
    text: str
    col: int


class _Line:
    """Tokens of one line with a cursor; raises RuleError with the position of the offending token."""

    def __init__(self, text: str, line: int, source: str) -> None:
        self.line, self.source, self.toks = line, source, []
        pos = 0
        while pos < len(text):
            m = _TOKEN.match(text, pos)
            if m is None:
                self.fail(f"unexpected character {text[pos]!r}", pos + 1)
            assert m is not None and m.lastgroup is not None
            if m.lastgroup not in ("ws", "comment"):
                self.toks.append(_Tok(m.lastgroup, m.group(), pos + 1))
            pos = m.end()
        self.i = 0
        self.end_col = len(text) + 1

    def fail(self, message: str, col: int | None = None) -> None:
        raise RuleError(message, source=self.source, line=self.line, col=col if col is not None else self.col)

    @property
    def col(self) -> int:
        return self.toks[self.i].col if self.i < len(self.toks) else self.end_col

    def peek(self, offset: int = 0) -> _Tok | None:
        j = self.i + offset
        return self.toks[j] if j < len(self.toks) else None

    def next(self, what: str) -> _Tok:
        tok = self.peek()
        if tok is None:
            self.fail(f"expected {what}, found end of line")
        assert tok is not None
        self.i += 1
        return tok

    def expect(self, text: str) -> _Tok:
        tok = self.next(repr(text))
        if tok.text != text:
            self.fail(f"expected {text!r}, found {tok.text!r}", tok.col)
        return tok

    def accept(self, text: str) -> bool:
        tok = self.peek()
        if tok is not None and tok.text == text and tok.kind in ("op", "arrow", "ident"):
            self.i += 1
            return True
        return False

    @property
    def done(self) -> bool:
        return self.i >= len(self.toks)


def _parse_number(tok: _Tok, line: _Line) -> float:
    try:
        value = float(tok.text)
    except ValueError:
        line.fail(f"bad number {tok.text!r}", tok.col)
    if math.isnan(value):
        line.fail("weight is not a number", tok.col)
    return value


def _is_variable(name: str) -> bool:
    return len(name) == 1 and name.islower()


class _Parser:
    def __init__(self, source: str, max_formulas: int) -> None:
        self.source = source
        self.max_formulas = max_formulas
        self.constraints: list[ConstraintDecl] = []
        self.formulas: list[Formula] = []

    # --- constraint declarations -------------------------------------------------------------------------
    def constraint(self, line: _Line, lineno: int) -> None:
        line.expect("constraint")
        name_tok = line.next("a constraint name")
        if name_tok.kind != "ident" or not re.fullmatch(r"[a-z][a-z0-9_]+", name_tok.text):
            line.fail("constraint names are lower_snake_case, at least two characters", name_tok.col)
        if vocab.known_predicate(name_tok.text):
            line.fail(f"constraint name {name_tok.text!r} clashes with a predicate", name_tok.col)
        if any(c.name == name_tok.text for c in self.constraints):
            line.fail(f"constraint {name_tok.text!r} is declared twice", name_tok.col)
        kind = line.next("'hard' or 'soft'")
        if kind.text not in ("hard", "soft"):
            line.fail(f"expected 'hard' or 'soft', found {kind.text!r}", kind.col)
        threshold: float | None = None
        nxt = line.peek()
        if nxt is not None and nxt.kind == "number":
            line.i += 1
            threshold = _parse_number(nxt, line)
            if not 0.0 < threshold <= 1.0:
                line.fail("a threshold must be in (0, 1]", nxt.col)
        line.expect(":")
        expr_col = line.col
        mask = self.action_expr(line)
        if mask == 0:
            line.fail("this constraint allows no action at all", expr_col)
        reason_tok = line.next("a quoted reason")
        if reason_tok.kind != "string":
            line.fail(f"expected a quoted reason, found {reason_tok.text!r}", reason_tok.col)
        if not line.done:
            line.fail(f"unexpected {line.toks[line.i].text!r} after the reason")
        reason = reason_tok.text[1:-1].replace('\\"', '"').replace("\\\\", "\\")
        self.constraints.append(
            ConstraintDecl(name_tok.text, kind.text == "hard", threshold, mask, reason.strip(), lineno)
        )

    def action_expr(self, line: _Line) -> int:
        mask = self.action_and(line)
        while line.accept("v") or line.accept("|"):
            mask |= self.action_and(line)
        return mask

    def action_and(self, line: _Line) -> int:
        mask = self.action_atom(line)
        while line.accept("^"):
            mask &= self.action_atom(line)
        return mask

    def action_atom(self, line: _Line) -> int:
        if line.accept("!"):
            return ALL_ACTIONS_MASK & ~self.action_atom(line)
        if line.accept("("):
            mask = self.action_expr(line)
            line.expect(")")
            return mask
        tok = line.next("an action predicate")
        found = vocab.action_predicate_mask(tok.text) if tok.kind == "ident" else None
        if found is None:
            names = sorted(vocab.ACTION_PREDICATES)
            line.fail(f"unknown action predicate {tok.text!r}{_suggest(tok.text, names)}", tok.col)
        assert found is not None
        return found

    # --- formulas ----------------------------------------------------------------------------------------
    def formula(self, line: _Line, lineno: int, text: str) -> None:
        if len(self.formulas) >= self.max_formulas:
            line.fail(f"more than {self.max_formulas} formulas", 1)
        weight: float | None = None
        first = line.peek()
        if first is not None and first.kind == "number":
            line.i += 1
            weight = _parse_number(first, line)
        body = [self.literal(line)]
        while line.accept("^"):
            body.append(self.literal(line))
        head: QueryLit | None = None
        if line.accept("=>"):
            neg_col = line.col
            negated = line.accept("!")
            lit = self.literal(line, allow_bare_constraint=True)
            if not isinstance(lit, QueryLit):
                line.fail("the head of a rule must be a constraint (or Zhat(constraint))", neg_col)
            assert isinstance(lit, QueryLit)
            head = QueryLit(lit.constraint, negated != lit.negated, lit.col)
        hard_dot = line.accept(".")
        if not line.done:
            line.fail(f"unexpected {line.toks[line.i].text!r}")
        if hard_dot and weight is not None and not math.isinf(weight):
            line.fail("a hard rule (ending in '.') takes no weight", first.col if first else 1)
        if weight is None and not hard_dot:
            line.fail("a soft formula needs a weight; a hard one ends with '.'", 1)
        if head is None and (len(body) != 1 or not isinstance(body[0], QueryLit)):
            line.fail("a formula without '=>' must be a single Zhat(...) literal (a prior)", 1)
        final_weight = math.inf if weight is None else weight
        self.formulas.append(Formula(final_weight, tuple(body), head, lineno, text.strip()))

    def literal(self, line: _Line, *, allow_bare_constraint: bool = False) -> LiteralT:
        start = line.col
        negated = line.accept("!")
        tok = line.next("a predicate")
        if tok.kind != "ident":
            line.fail(f"expected a predicate, found {tok.text!r}", tok.col)
        if tok.text in ("Zhat", "Z"):
            return self.z_literal(line, tok, negated)
        if allow_bare_constraint or not vocab.known_predicate(tok.text):
            if any(c.name == tok.text for c in self.constraints) or _is_variable(tok.text):
                if allow_bare_constraint:
                    return QueryLit(tok.text, negated, tok.col)
                line.fail(f"write Zhat({tok.text}) to use a constraint in a rule body", tok.col)
        lag: Lag = 0
        if line.accept("@"):
            lag_tok = line.next("a lag such as -1 or *")
            if lag_tok.text == "*":
                lag = "*"
            elif lag_tok.kind == "number" and re.fullmatch(r"[+-]?\d+", lag_tok.text):
                lag = int(lag_tok.text)
                if lag > 0:
                    line.fail("lags count back in time: use @-1 for the previous step", lag_tok.col)
            else:
                line.fail(f"bad lag {lag_tok.text!r}: use @-k or @*", lag_tok.col)
        low = tok.text.lower()
        if low == vocab.SEEN:
            return PredicateLit(tok.text, "seen", negated, lag, start)
        if vocab.env_predicate_bit(low) is not None:
            return PredicateLit(tok.text, "env", negated, lag, start)
        if vocab.target_predicate(low) is not None:
            return PredicateLit(tok.text, "target", negated, lag, start)
        if vocab.action_predicate_mask(low) is not None:
            line.fail(
                f"action predicate {tok.text!r} belongs in a constraint declaration's allowed actions, "
                "not in a rule body",
                tok.col,
            )
        if allow_bare_constraint:
            line.fail(
                f"unknown constraint {tok.text!r}{_suggest(tok.text, self._constraint_names())}", tok.col
            )
        line.fail(f"unknown predicate {tok.text!r}{_suggest_predicate(tok.text)}", tok.col)
        raise AssertionError("unreachable")

    def z_literal(self, line: _Line, tok: _Tok, negated: bool) -> LiteralT:
        lag = 0
        if tok.text == "Z":
            line.expect("@")
            lag_tok = line.next("a lag such as -1")
            if lag_tok.kind != "number" or not re.fullmatch(r"[+-]?\d+", lag_tok.text):
                line.fail(f"bad lag {lag_tok.text!r}: Z takes a fixed lag such as @-1", lag_tok.col)
            lag = int(lag_tok.text)
            if lag > 0:
                line.fail("lags count back in time: use @-1 for the previous step", lag_tok.col)
        line.expect("(")
        name_tok = line.next("a constraint name")
        if not _is_variable(name_tok.text) and not any(c.name == name_tok.text for c in self.constraints):
            line.fail(
                f"unknown constraint {name_tok.text!r}{_suggest(name_tok.text, self._constraint_names())}"
                " (declare constraints before the rules that use them)",
                name_tok.col,
            )
        line.expect(")")
        if tok.text == "Z":
            return ZLit(name_tok.text, negated, lag, tok.col)
        return QueryLit(name_tok.text, negated, tok.col)

    def _constraint_names(self) -> list[str]:
        return [c.name for c in self.constraints]


def _suggest(word: str, candidates: list[str]) -> str:
    close = difflib.get_close_matches(word.lower(), [c.lower() for c in candidates], n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _suggest_predicate(word: str) -> str:
    pool = list(vocab.ENV_PREDICATES) + [vocab.SEEN]
    low = word.lower()
    # Target names are many; suggest among those sharing the first token to keep this cheap.
    head = low.split("_", 1)[0]
    pool += [n for n in vocab._TARGETS if n.startswith(head)]
    suggestion = _suggest(low, pool)
    return suggestion or f"; known: {vocab.describe_vocabulary()}"


def parse_rules(text: str, *, source: str = "<rules>", max_formulas: int = 10_000) -> RuleSet:
    """Parse and validate a rule file; raises :class:`RuleError` with ``file:line:col``."""
    parser = _Parser(source, max_formulas)
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = _Line(raw, lineno, source)
        if line.done:
            continue
        if line.toks[0].text == "constraint" and line.toks[0].kind == "ident":
            parser.constraint(line, lineno)
        else:
            parser.formula(line, lineno, raw)
    rules = RuleSet(tuple(parser.constraints), tuple(parser.formulas), source, rules_version(text))
    validate(rules)
    return rules


def rules_version(text: str) -> str:
    """The version of a rule set: the first 16 hex digits of the SHA-256 of its text (UTF-8), so an operator
    can tell which file decided with ``sha256sum FILE | cut -c1-16``."""
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def validate(rules: RuleSet) -> None:
    """Semantic checks beyond syntax: a fallback action always exists, hard rules can always be met, ..."""
    if not rules.constraints:
        raise RuleError("no constraints are declared", source=rules.source, line=1, col=1)
    names = {c.name for c in rules.constraints}
    for f in rules.formulas:
        variables = {
            lit.constraint for lit in (*f.body, f.head) if isinstance(lit, ZLit | QueryLit) and lit.constraint
        } - names
        if len(variables) > 1:
            raise RuleError(
                f"one constraint variable per formula, found {sorted(variables)}",
                source=rules.source,
                line=f.line,
                col=1,
            )
        if f.hard and (f.head is None or f.head.negated):
            if (
                f.head is None
                and len(f.body) == 1
                and isinstance(f.body[0], QueryLit)
                and not f.body[0].negated
            ):
                continue
            raise RuleError(
                "a hard formula must conclude a constraint positively: a hard rule may switch a constraint on,"
                " never force it off (so the all-active state always satisfies the hard rules)",
                source=rules.source,
                line=f.line,
                col=1,
            )
        targets = [lit for lit in f.body if isinstance(lit, PredicateLit) and lit.kind in ("target", "seen")]
        if targets and all(lit.negated for lit in targets):
            raise RuleError(
                "a negated target predicate needs a positive target predicate in the same body to name the entity",
                source=rules.source,
                line=f.line,
                col=targets[0].col,
            )
    hard = [c for c in rules.constraints if c.hard]
    joint = ALL_ACTIONS_MASK
    for c in hard:
        joint &= c.allowed_mask
        if joint == 0:
            culprits = _conflicting_subset(hard)
            raise RuleError(
                f"hard constraints {', '.join(culprits)} cannot all hold at once: no action is allowed by all of "
                "them, so there would be no guaranteed-safe fallback",
                source=rules.source,
                line=c.line,
                col=1,
            )


def _conflicting_subset(hard: list[ConstraintDecl]) -> list[str]:
    """A small set of hard constraints with no common allowed action (a pair if one exists)."""
    for i, a in enumerate(hard):
        for b in hard[i + 1 :]:
            if a.allowed_mask & b.allowed_mask == 0:
                return [a.name, b.name]
    return [c.name for c in hard]


def allowed_actions(mask: int) -> list[Action]:
    return [Action.from_index(i) for i in range(ACTION_COUNT) if mask >> i & 1]
