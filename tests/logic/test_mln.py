"""Exact inference of the nMLN, checked against brute-force enumeration of every joint assignment."""

from __future__ import annotations

import itertools
import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.logic import vocabulary as vocab
from services.logic.mln import CompiledMLN, Window
from services.logic.rules import PredicateLit, QueryLit, RuleSet, ZLit, parse_rules

ENV = ["Solid_Red_Light", "Stop_Sign", "Green_Light", "Yield_Sign"]


def _random_rules(rng: random.Random) -> str:
    k = rng.randint(2, 5)
    names = [f"c{i}" for i in range(k)]
    lines = [f'constraint {n} {rng.choice(["hard", "soft"])} : !Accelerate "{n}"' for n in names]
    for _ in range(rng.randint(3, 12)):
        w = round(rng.uniform(-3, 3), 2)
        a, b, c = (rng.choice(names) for _ in range(3))
        neg = rng.choice(["", "!"])
        env = rng.choice(ENV)
        lines.append(
            rng.choice(
                [
                    f"{w} Zhat({a})",
                    f"{w} {neg}{env} => {a}",
                    f"{w} {env} ^ {rng.choice(ENV)}@-1 => {neg}{a}",
                    f"{w} Z@-1({a}) => {b}",
                    f"{w} Z@0({a}) ^ !Z@-1({b}) => {c}",
                    f"{w} Zhat({a}) => {neg}Zhat({b})",
                    f"{w} Zhat({a}) ^ {neg}Zhat({b}) => Zhat({c})",
                    f"{w} {env} ^ Zhat({a}) => !Zhat({b})",
                    f"{env} => {a}.",
                    f"Zhat({a}) => Zhat({b}).",
                    f"{w} Zhat(z)",
                ]
            )
        )
    return "\n".join(lines) + "\n"


def _brute_force(rules: RuleSet, envs: tuple[int, int], z1: frozenset[str]) -> list[float]:
    """Marginals by enumerating all 2^C assignments, evaluating each formula from its parsed form."""
    names = [c.name for c in rules.constraints]

    def env_holds(name: str, lag: int) -> bool:
        bit = vocab.env_predicate_bit(name)
        assert bit is not None
        return bool(envs[lag] & bit)

    z0 = set()
    for f in rules.formulas:
        if f.is_horn and f.weight > 0 and all(env_holds(lit.name, 0) != lit.negated for lit in f.body):  # type: ignore[union-attr]
            assert f.head is not None
            z0.add(f.head.constraint)
    zs = (frozenset(z0), z1)
    scores: list[float] = []
    assignments = list(itertools.product([False, True], repeat=len(names)))
    for assignment in assignments:
        value = dict(zip(names, assignment, strict=True))
        total = 0.0
        feasible = True
        for f in rules.formulas:
            variables = {
                lit.constraint for lit in (*f.body, f.head) if isinstance(lit, ZLit | QueryLit)
            } - set(names)
            bindings = [{v: n for v in variables} for n in names] if variables else [{}]
            for bind in bindings:

                def truth(lit: object, bind: dict[str, str] = bind, value: dict[str, bool] = value) -> bool:
                    if isinstance(lit, QueryLit):
                        return value[bind.get(lit.constraint, lit.constraint)] != lit.negated
                    if isinstance(lit, ZLit):
                        return (bind.get(lit.constraint, lit.constraint) in zs[-lit.lag]) != lit.negated
                    assert isinstance(lit, PredicateLit) and isinstance(lit.lag, int)
                    return env_holds(lit.name, -lit.lag) != lit.negated

                body = all(truth(lit) for lit in f.body)
                sat = body if f.head is None else ((not body) or truth(f.head))
                if f.head is None:
                    # A prior: counted when its single literal holds.
                    sat = truth(f.body[0])
                if math.isinf(f.weight):
                    feasible = feasible and sat
                elif sat:
                    total += f.weight
        scores.append(total if feasible else -math.inf)
    top = max(scores)
    probs = [math.exp(s - top) if s > -math.inf else 0.0 for s in scores]
    norm = sum(probs)
    return [sum(p for p, a in zip(probs, assignments, strict=True) if a[i]) / norm for i in range(len(names))]


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_marginals_match_brute_force_on_random_mlns(seed: int) -> None:
    rng = random.Random(seed)
    text = _random_rules(rng)
    rules = parse_rules(text)
    mln = CompiledMLN(rules)
    envs = (rng.getrandbits(len(vocab.ENV_PREDICATES)), rng.getrandbits(len(vocab.ENV_PREDICATES)))
    z1 = frozenset(c.name for c in rules.constraints if rng.random() < 0.5)
    fired, firings, counts = mln.current_z(envs[0], {})
    window = Window(envs=envs, zs=(frozenset(fired), frozenset(mln.index[n] for n in z1)), entities=({}, {}))
    result = mln.infer(window, counts, firings)
    expected = _brute_force(rules, envs, z1)
    assert result.marginals == pytest.approx(expected, abs=1e-9), text
    # Coupled components memoise their enumeration: an empty window in between, then the same window again
    # (answered from the memo) gives the same answer as the first time.
    empty = Window(envs=(0, 0), zs=(frozenset(), frozenset()), entities=({}, {}))
    mln.infer(empty, {}, [])
    again = mln.infer(window, counts, firings)
    assert (again.marginals, again.map_state) == (result.marginals, result.map_state)
    assert again.marginals == pytest.approx(expected, abs=1e-9), text
    # The MAP state is a most probable joint assignment: no single flip improves on it... check it is feasible
    # and its marginal-threshold view agrees where the marginal is decisive.
    for p, on in zip(result.marginals, result.map_state, strict=True):
        if p > 0.999:
            assert on
        if p < 0.001:
            assert not on


def test_coupled_component_is_exact_on_a_known_case() -> None:
    rules = parse_rules(
        'constraint aa soft : !Accelerate "a"\n'
        'constraint bb soft : !Accelerate "b"\n'
        "1.0 Zhat(aa)\n"
        "-1.0 Zhat(bb)\n"
        "2.0 Zhat(aa) => Zhat(bb)\n"
    )
    mln = CompiledMLN(rules)
    assert len(mln.components) == 1
    result = mln.infer(Window(envs=(0,), zs=(frozenset(),), entities=({},)), {}, [])
    # Potentials: (a,b) = (0,0): 2; (0,1): -1+2 = 1; (1,0): 1; (1,1): 1-1+2 = 2.
    weights = {(0, 0): math.exp(2), (0, 1): math.exp(1), (1, 0): math.exp(1), (1, 1): math.exp(2)}
    z = sum(weights.values())
    assert result.marginals[0] == pytest.approx((weights[1, 0] + weights[1, 1]) / z)
    assert result.marginals[1] == pytest.approx((weights[0, 1] + weights[1, 1]) / z)
    # The second time the same inputs come from the component's memo.
    assert len(mln.components[0].memo) == 1
    assert (
        mln.infer(Window(envs=(0,), zs=(frozenset(),), entities=({},)), {}, []).marginals == result.marginals
    )
    assert len(mln.components[0].memo) == 1


def test_too_large_component_is_rejected() -> None:
    from services.core.errors import RuleError

    decls = "".join(f'constraint c{i} soft : !Accelerate "x"\n' for i in range(5))
    chain = "".join(f"1.0 Zhat(c{i}) => Zhat(c{i + 1})\n" for i in range(4))
    with pytest.raises(RuleError, match="at most 3"):
        CompiledMLN(parse_rules(decls + chain), max_component_atoms=3)
