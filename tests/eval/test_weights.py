from __future__ import annotations

import math

import numpy as np
import pytest

from services.core.domain import (
    Action,
    ActionInput,
    EgoState,
    Entity,
    EntityClass,
    Lateral,
    Longitudinal,
    Step,
)
from services.eval.weights import (
    Rollout,
    dataset,
    fit,
    hand_weights,
    labels,
    log_likelihood,
    save_rules,
    soft_bounds,
    step_features,
)
from services.logic.engine import SafetyLogic, StepRecord
from services.logic.rules import parse_rules
from services.logic.settings import DEFAULT_RULES, LogicSettings

TINY = """
constraint keep_distance hard : Stop v Decelerate "Lead vehicle closing fast."
constraint caution soft 0.6 : !Accelerate "A vehicle is \\"near\\"."
Front_Center_Vehicle_Closing_Fast => keep_distance.
1.5  Front_Vehicle_Near => caution
-1.0 Zhat(z)
2.0  Z@-1(keep_distance) => keep_distance   // persistence
0.5  Front_Vehicle_Near@-1 => caution
"""


def _step(seq: int, entities: tuple[Entity, ...]) -> Step:
    return Step(
        session_id="s",
        seq=seq,
        timestamp=float(seq),
        action=ActionInput(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.KEEP),
        entities=entities,
        ego=EgoState(speed=20.0),
    )


def test_fit_recovers_known_weights() -> None:
    pytest.importorskip("torch")
    rng = np.random.default_rng(0)
    n = 6_000
    X = np.column_stack(
        [np.ones(n), rng.poisson(0.8, n), rng.integers(0, 2, n), np.zeros(n), rng.poisson(0.5, n)]
    ).astype(np.float64)
    X[:, 4] = 0.0  # a hard formula's counts do not enter the fit
    true = np.array([-1.5, 1.2, -0.8, 0.0, 0.0])
    y = (rng.random(n) < 1.0 / (1.0 + np.exp(-(X @ true)))).astype(np.float64)
    init = np.array([0.0, 0.0, 0.0, 3.0, math.inf])  # column 3 has no data, the last formula is hard
    w = fit(X, y, init, center=np.zeros(5), l2=1e-3)
    assert w[:3] == pytest.approx(true[:3], abs=0.2)
    assert w[3] == 3.0 and math.isinf(w[4])
    assert log_likelihood(X, y, w) > log_likelihood(X, y, np.array([0.0, 0.0, 0.0, 3.0, math.inf]))
    # Bounds clamp the soft weights.
    bounded = fit(X, y, init, center=np.zeros(5), l2=1e-3, lower=np.full(5, -1.0), upper=np.full(5, 1.0))
    assert bounded[0] == pytest.approx(-1.0) and bounded[1] == pytest.approx(1.0)


def test_save_rules_round_trips() -> None:
    for text, source in ((DEFAULT_RULES.read_text(encoding="utf-8"), "default"), (TINY, "tiny")):
        rules = parse_rules(text, source=source)
        lo, hi = soft_bounds(rules)
        rng = np.random.default_rng(1)
        w = hand_weights(rules)
        soft = np.isfinite(w)
        w[soft] = rng.uniform(lo[soft], hi[soft])
        saved = save_rules(rules, w)
        back = parse_rules(saved, source="saved")
        assert [(c.name, c.hard, c.threshold, c.allowed_mask, c.reason) for c in back.constraints] == [
            (c.name, c.hard, c.threshold, c.allowed_mask, c.reason) for c in rules.constraints
        ]
        assert len(back.formulas) == len(rules.formulas)
        for a, b, wk in zip(rules.formulas, back.formulas, w, strict=True):
            assert a.body == b.body or len(a.body) == len(b.body)
            assert a.hard == b.hard
            if not a.hard:
                assert b.weight == pytest.approx(wk, rel=1e-3)
        # Hand-set weights come back exactly.
        again = parse_rules(save_rules(rules, hand_weights(rules)))
        assert [f.weight for f in again.formulas] == [f.weight for f in rules.formulas]
    with pytest.raises(ValueError):
        save_rules(rules, [1.0])


def test_feature_counts_on_a_scripted_sequence() -> None:
    rules = parse_rules(TINY, source="tiny")
    logic = SafetyLogic(rules, LogicSettings(order=4))
    kd, caution = 0, 1
    k_horn, k_near, k_prior, k_persist, k_near_lag = range(5)
    lead = Entity(id="car", cls=EntityClass.CAR, position=(6.0, 0.0), velocity=(-8.0, 0.0))
    side = Entity(id="van", cls=EntityClass.CAR, position=(5.0, 0.3), velocity=(0.0, 0.0))
    history: list[StepRecord] = []
    seen = []
    for seq, ents in ((1, (lead, side)), (2, ()), (3, ())):
        assessment, feats = step_features(logic, _step(seq, ents), history)
        seen.append(feats)
        history.append(assessment.record)
        w = hand_weights(rules)
        u = feats.counts @ np.where(np.isinf(w), 0.0, w)
        for a, p in enumerate(assessment.marginals):
            if not feats.clamped[a]:
                assert p == pytest.approx(1.0 / (1.0 + math.exp(-u[a])))
    s1, s2, s3 = seen
    # Step 1: the lead vehicle closes fast (hard rule: keep_distance clamped); two vehicles are near.
    assert s1.clamped.tolist() == [True, False]
    assert s1.counts[caution].tolist() == [0, 2, 1, 0, 0]
    assert s1.counts[kd, k_prior] == 1 and s1.counts[kd, k_persist] == 0
    # Step 2: nothing in view; keep_distance persists from Z@-1, the near vehicles count at lag 1.
    assert not s2.clamped.any()
    assert s2.counts[kd].tolist() == [0, 0, 1, 1, 0]
    assert s2.counts[caution].tolist() == [0, 0, 1, 0, 2]
    # Step 3: only the prior is left.
    assert s3.counts[kd].tolist() == [0, 0, 1, 0, 0] and s3.counts[caution].tolist() == [0, 0, 1, 0, 0]
    assert k_horn == 0 and k_near == 1 and k_near_lag == 4


def test_hindsight_labels_and_dataset() -> None:
    rules = parse_rules(TINY, source="tiny")
    keep = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.KEEP).index
    accel = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.ACCELERATE).index
    stop = Action(lateral=Lateral.STRAIGHT, longitudinal=Longitudinal.STOP).index
    steps = 5
    counts = np.zeros((steps, 2, 5))
    clamped = np.zeros((steps, 2), dtype=np.bool_)
    clamped[0, 0] = True
    r = Rollout(0, True, counts, clamped, (keep, keep, accel, stop, keep), 0.0)
    y = labels(r, rules, horizon=3)
    # Steps 2..4 precede the crash: keep_distance excludes accelerate/keep, caution excludes accelerate.
    assert y.tolist() == [[0, 0], [0, 0], [1, 1], [0, 0], [1, 0]]
    d = dataset([r], rules, horizon=3)
    assert d.X.shape == (9, 5) and d.y.sum() == 3 and d.clamped == 1
    assert labels(Rollout(1, False, counts, clamped, (accel,) * 5, 0.0), rules).sum() == 0
