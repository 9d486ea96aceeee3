"""Learning the nMLN rule weights from logged rollouts (issue #7, "Weights").

guardad-weights: python -m services.eval.weights --train-seeds 20 --test-seeds 20 --out results/eval

1. Data. The noisy expert (p=0.1) drives highway-fast-v0 with the guard in shadow mode (it assesses every step,
   nothing is changed). Per step and constraint z we log the feature vector f_k(z): for each (source) formula k,
   the number of its groundings that push Zhat(z) (a variable formula such as ``-1.5 Zhat(z)`` shares one weight
   over every constraint). The counts come from the engine's own grounding (``CompiledMLN.current_z`` and
   ``CompiledMLN._ground_count``), so Σ_k w_k f_k(z) is exactly the engine's unary potential and
   sigmoid(·) its marginal; a constraint put in force by a hard rule is *clamped* (p = 1 whatever the weights).
2. Labels by hindsight: z "should have been active" at step t when the episode crashed within ``horizon`` steps
   of t (the crash follows the actions of steps c-H+1..c, c the last step) and the executed action at t is
   outside z's allowed set. Everything else is a negative.
3. Model: for single-atom formulas (the default rules' temporal and Horn rules),
   p(Zhat(z)=1) = sigmoid(Σ_k w_k f_k(z)); the soft weights maximise the conditional log-likelihood of the labels
   minus an L2 penalty towards the hand-set weights (torch autograd, LBFGS), hard rules fixed, clamped pairs left
   out, soft weights kept in [-W, W] (positive Horn rules stay positive, so Z_t keeps its meaning).
4. Evaluation on disjoint held-out seeds: held-out log-likelihood under both weight sets, and GuardAD (n=4)
   closed loop with the hand-set vs the learned rule file.

torch is optional: it is only imported by :func:`fit` (``pip install torch``).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from services.core.domain import ALL_ACTIONS_MASK, Action, Step
from services.logic import vocabulary as vocab
from services.logic.engine import Assessment, SafetyLogic, StepRecord
from services.logic.mln import Window
from services.logic.rules import RuleSet, parse_rules

if TYPE_CHECKING:
    from services.eval.runner import Episode

FloatArray = npt.NDArray[np.float64]
WEIGHT_LIMIT = 8.0
HORN_MIN = 0.05


# --- features -------------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class StepFeatures:
    """One step's feature counts: ``counts[z, k]`` for constraint z and source formula k (``rules.formulas``
    order); ``clamped[z]`` when a hard rule puts z in force; ``coupled[z]`` when z sits in a coupling
    component (not a single-atom model; left out of the fit)."""

    counts: FloatArray  # (constraints, formulas)
    clamped: npt.NDArray[np.bool_]
    coupled: npt.NDArray[np.bool_]


def step_features(
    logic: SafetyLogic,
    step: Step,
    history: Sequence[StepRecord] = (),
    *,
    order: int | None = None,
    tracks: Sequence[str] | None = None,
    velocities: Sequence[tuple[float, float] | None] | None = None,
    approaching: Sequence[bool | None] | None = None,
) -> tuple[Assessment, StepFeatures]:
    """Assess ``step`` (as :meth:`SafetyLogic.assess` does) and count, per (constraint, formula), the groundings
    behind each query atom's unary potential, rebuilding the engine's window from its own records."""
    assessment = logic.assess(
        step, history, order=order, tracks=tracks, velocities=velocities, approaching=approaching
    )
    return assessment, window_features(logic, assessment.record, history, order=order)


def window_features(
    logic: SafetyLogic, record: StepRecord, history: Sequence[StepRecord] = (), *, order: int | None = None
) -> StepFeatures:
    """Feature counts of an assessed step (its record, with masks) over the window ``history`` gives."""
    mln = logic.mln
    n = logic.settings.order if order is None else order
    past = list(history[-(n - 1) :]) if n > 1 else []
    masks = logic._masks(record)
    fired, _, horn_counts = mln.current_z(record.env, masks)
    window = Window(
        envs=(record.env, *(r.env for r in reversed(past))),
        zs=(frozenset(fired), *(logic._z_indices(r) for r in reversed(past))),
        entities=(masks, *(logic._masks(r) for r in reversed(past))),
    )
    source = {id(f): k for k, f in enumerate(logic.rules.formulas)}
    m = len(mln.constraint_names)
    counts = np.zeros((m, len(logic.rules.formulas)), dtype=np.float64)
    clamped = np.zeros(m, dtype=np.bool_)
    for fi, count in horn_counts.items():
        f = mln.formulas[fi]
        assert f.horn_head is not None
        if f.hard:
            clamped[f.horn_head] = True
        else:
            counts[f.horn_head, source[id(f.source)]] += count
    for f in mln.priors:
        t0, t1 = f.table
        if f.hard:
            clamped[f.atoms[0]] |= t1 and not t0
        else:
            counts[f.atoms[0], source[id(f.source)]] += int(t1) - int(t0)
    for f in mln.evidential:
        g = len(mln._ground_count(f, window))
        if not g:
            continue
        t0, t1 = f.table
        if f.hard:
            clamped[f.atoms[0]] |= t1 and not t0
        else:
            counts[f.atoms[0], source[id(f.source)]] += g * (int(t1) - int(t0))
    coupled = np.array([a in mln.in_component for a in range(m)], dtype=np.bool_)
    return StepFeatures(counts, clamped, coupled)


def hand_weights(rules: RuleSet) -> FloatArray:
    return np.array([f.weight for f in rules.formulas], dtype=np.float64)


def soft_bounds(rules: RuleSet) -> tuple[FloatArray, FloatArray]:
    """Per-formula weight bounds: [-W, W], positive Horn rules [HORN_MIN, W]; hard ones are not fitted."""
    lo = np.full(len(rules.formulas), -WEIGHT_LIMIT)
    hi = np.full(len(rules.formulas), WEIGHT_LIMIT)
    for k, f in enumerate(rules.formulas):
        if f.is_horn and f.weight > 0:
            lo[k] = HORN_MIN
    return lo, hi


# --- the model ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Dataset:
    """Unclamped, single-atom (step, constraint) pairs: features X (pairs, formulas), labels y."""

    X: FloatArray
    y: FloatArray
    clamped: int = 0  # pairs left out because a hard rule clamps them
    clamped_positive: int = 0


def log_likelihood(X: FloatArray, y: FloatArray, w: FloatArray) -> float:
    """Σ log p(y | x; w) of the logistic model (numerically stable), hard formulas (inf) ignored."""
    wf = np.where(np.isinf(w), 0.0, w)
    u = X @ wf
    return float(np.sum(y * u - np.logaddexp(0.0, u)))


def fit(
    X: FloatArray,
    y: FloatArray,
    init: FloatArray,
    *,
    free: npt.NDArray[np.bool_] | None = None,
    center: FloatArray | None = None,
    l2: float = 1.0,
    lower: FloatArray | None = None,
    upper: FloatArray | None = None,
    iterations: int = 200,
) -> FloatArray:
    """Maximise Σ log p(y|x; w) - l2/2 ||w - center||² over the free weights (LBFGS, torch autograd); the rest
    (hard rules, formulas with no data) keep ``init``. Bounds are enforced by clamping after the fit."""
    import torch

    k = X.shape[1]
    free_mask = np.isfinite(init) if free is None else free & np.isfinite(init)
    free_mask = free_mask & (np.abs(X).sum(axis=0) > 0)
    start = np.where(np.isfinite(init), init, 0.0)
    centre = start if center is None else np.where(np.isfinite(center), center, 0.0)
    lo = np.full(k, -np.inf) if lower is None else lower
    hi = np.full(k, np.inf) if upper is None else upper
    start = np.clip(start, lo, hi)
    idx = np.flatnonzero(free_mask)
    if idx.size == 0 or X.shape[0] == 0:
        return np.where(np.isfinite(init), start, init)
    xt = torch.as_tensor(X, dtype=torch.float64)
    yt = torch.as_tensor(y, dtype=torch.float64)
    fixed = torch.as_tensor(np.where(free_mask, 0.0, start), dtype=torch.float64)
    sel = torch.as_tensor(idx)
    c = torch.as_tensor(centre[idx], dtype=torch.float64)
    lo_t = torch.as_tensor(lo[idx], dtype=torch.float64)
    hi_t = torch.as_tensor(hi[idx], dtype=torch.float64)
    theta = torch.tensor(start[idx], dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([theta], lr=1.0, max_iter=iterations, line_search_fn="strong_wolfe")

    def weights() -> torch.Tensor:
        return fixed.index_put((sel,), torch.minimum(torch.maximum(theta, lo_t), hi_t))

    def closure() -> torch.Tensor:
        opt.zero_grad()
        u = xt @ weights()
        nll = torch.sum(torch.nn.functional.softplus(u) - yt * u)
        loss = nll + 0.5 * l2 * torch.sum((theta - c) ** 2)
        loss.backward()  # type: ignore[no-untyped-call]
        return loss

    opt.step(closure)  # type: ignore[no-untyped-call]
    out = np.where(np.isfinite(init), start, init).astype(np.float64)
    out[idx] = np.clip(theta.detach().numpy(), lo[idx], hi[idx])
    return out


# --- rule files -----------------------------------------------------------------------------------------------
_WEIGHT = re.compile(r"^(\s*)([+-]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)(?=\s)")


def _mask_expr(mask: int) -> str:
    """An allowed-action expression with exactly this mask."""
    return _mask_expr_lower(mask).title().replace(" V ", " v ")


def _mask_expr_lower(mask: int) -> str:
    preds = sorted(vocab.ACTION_PREDICATES, key=lambda n: (bin(vocab.ACTION_PREDICATES[n]).count("1"), n))
    for name in preds:
        if vocab.ACTION_PREDICATES[name] == mask:
            return name
    for name in preds:
        if ALL_ACTIONS_MASK & ~vocab.ACTION_PREDICATES[name] == mask:
            return f"!{name}"
    covered = 0
    used: list[str] = []
    for name in reversed(preds):  # the largest predicates inside the mask first
        pm = vocab.ACTION_PREDICATES[name]
        if pm & ~mask == 0 and pm & ~covered:
            used.append(name)
            covered |= pm
    if covered == mask:
        return " v ".join(used)
    terms = []
    for i in range(mask.bit_length()):
        if mask >> i & 1:
            a = Action.from_index(i)
            terms.append(f"({_lateral_name(a)} ^ {_longitudinal_name(a)})")
    return " v ".join(terms)


def _single(bit: int, axis_names: Sequence[str]) -> str:
    for name in axis_names:
        if vocab.ACTION_PREDICATES[name] & bit:
            return name
    raise AssertionError("no predicate for this action")


def _lateral_name(a: Action) -> str:
    names = [n for n in vocab.ACTION_PREDICATES if _axis(n) == "lateral"]
    return _single(1 << a.index, names)


def _longitudinal_name(a: Action) -> str:
    names = [n for n in vocab.ACTION_PREDICATES if _axis(n) == "longitudinal"]
    return _single(1 << a.index, names)


def _axis(name: str) -> str:
    """Predicates whose mask is one full lateral row (4 actions, one per longitudinal) or column."""
    mask = vocab.ACTION_PREDICATES[name]
    lats = {Action.from_index(i).lateral for i in range(mask.bit_length()) if mask >> i & 1}
    longs = {Action.from_index(i).longitudinal for i in range(mask.bit_length()) if mask >> i & 1}
    if len(lats) == 1 and len(longs) == 4:
        return "lateral"
    if len(longs) == 1 and len(lats) == 5:
        return "longitudinal"
    return "other"


def _fmt(w: float) -> str:
    text = f"{w:.4g}"
    return text if re.fullmatch(r"[+-]?\d+", text) is None else f"{text}.0"


def save_rules(rules: RuleSet, weights: Sequence[float] | FloatArray) -> str:
    """The rule file with ``weights`` (one per ``rules.formulas``, hard ones ignored) in place of the soft
    formulas' weights; constraint declarations are regenerated (same allowed sets, thresholds, reasons) and
    formulas keep their original text and comments."""
    if len(weights) != len(rules.formulas):
        raise ValueError(f"{len(weights)} weights for {len(rules.formulas)} formulas")
    lines = [
        f"// Learned from {Path(rules.source).name} by services.eval.weights (soft weights only; hard rules kept)."
    ]
    for c in rules.constraints:
        kind = "hard" if c.hard else "soft"
        thr = f" {c.threshold:g}" if c.threshold is not None else ""
        reason = c.reason.replace("\\", "\\\\").replace('"', '\\"')
        lines.append(f'constraint {c.name} {kind}{thr} : {_mask_expr(c.allowed_mask)} "{reason}"')
    for f, w in zip(rules.formulas, weights, strict=True):
        if f.hard:
            lines.append(f.text)
            continue
        if not math.isfinite(float(w)):
            raise ValueError(f"line {f.line}: a soft formula needs a finite weight, got {w}")
        m = _WEIGHT.match(f.text)
        if m is None:
            raise ValueError(f"line {f.line}: cannot find the weight in {f.text!r}")
        lines.append(f"{_fmt(float(w))}{f.text[m.end(2) :]}")
    return "\n".join(lines) + "\n"


# --- data collection ------------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Rollout:
    seed: int
    crashed: bool
    counts: FloatArray  # (steps, constraints, formulas)
    clamped: npt.NDArray[np.bool_]  # (steps, constraints)
    executed: tuple[int, ...]  # action index executed per step
    marginal_error: float  # max |sigmoid(w·f) - engine marginal| over unclamped atoms (a self-check)


def _track_namer(seq: int) -> Callable[[int], str]:
    def name(i: int) -> str:
        return f"t{seq}.{i}"

    return name


def _rollouts(args: tuple[Sequence[int], str, int | None, float]) -> list[Rollout]:
    seeds, env_name, duration, p = args
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    from services.eval.adapters import LANE_HALF_WIDTH_M, HighwayEnv, base_action, to_step
    from services.eval.adapters import structured as structured_action
    from services.eval.policies import NoisyExpert
    from services.logic.settings import LogicSettings
    from services.logic.tracking import Tracker, TrackerSettings

    settings = LogicSettings.model_validate({"lane_half_width_m": LANE_HALF_WIDTH_M, "store": "memory"})
    logic = SafetyLogic.from_settings(settings)
    w = hand_weights(logic.rules)
    env = HighwayEnv(env_name, config={"duration": duration} if duration else None)
    policy = NoisyExpert(p=p)
    dt = 1.0 / env.policy_frequency
    out = []
    try:
        for seed in seeds:
            policy.reset(seed)
            scene = env.reset(seed)
            tracker = Tracker(
                TrackerSettings(
                    max_distance_m=settings.tracker_max_distance_m,
                    max_missed_steps=settings.tracker_max_missed_steps,
                )
            )
            history: list[StepRecord] = []
            counts, clamps, executed = [], [], []
            err = 0.0
            crashed = False
            for t in range(env.duration):
                meta = policy.act(scene).meta or "IDLE"
                action = base_action(meta)
                step = to_step(
                    scene,
                    session_id=f"w/{seed}",
                    seq=t + 1,
                    timestamp=t * dt,
                    action=structured_action(action),
                )
                assoc = tracker.associate(
                    step.entities,
                    step.timestamp,
                    [(r.timestamp, r.entities) for r in history],
                    new_id=_track_namer(t + 1),
                    ego_speed=step.ego.speed,
                    ego_yaw_rate=step.ego.yaw_rate,
                    history_turns=[r.turn for r in history],
                )
                assessment, feats = step_features(
                    logic,
                    step,
                    history,
                    tracks=assoc.tracks,
                    velocities=assoc.velocities,
                    approaching=assoc.approaching_from_scale,
                )
                u = feats.counts @ np.where(np.isinf(w), 0.0, w)
                for a, pm in enumerate(assessment.marginals):
                    if not feats.clamped[a] and not feats.coupled[a]:
                        err = max(err, abs(1.0 / (1.0 + math.exp(-u[a])) - pm))
                counts.append(feats.counts)
                clamps.append(feats.clamped | feats.coupled)
                executed.append(action.index)
                history = [*history, assessment.record][-settings.window_length :]
                scene, crashed, done, _ = env.step(meta)
                if crashed or done:
                    break
            out.append(Rollout(seed, crashed, np.array(counts), np.array(clamps), tuple(executed), err))
    finally:
        env.close()
    return out


def collect(
    seeds: Sequence[int],
    *,
    env: str = "highway-fast-v0",
    duration: int | None = None,
    p: float = 0.1,
    workers: int = 1,
) -> list[Rollout]:
    """Shadow-mode rollouts of the noisy expert with per-step feature counts (in ``workers`` processes)."""
    chunks = [list(seeds[i::workers]) for i in range(max(workers, 1))]
    chunks = [c for c in chunks if c]
    if workers <= 1 or len(chunks) <= 1:
        results = [_rollouts((list(seeds), env, duration, p))]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_rollouts, [(c, env, duration, p) for c in chunks]))
    by_seed = {r.seed: r for chunk in results for r in chunk}
    return [by_seed[s] for s in seeds]


def labels(rollout: Rollout, rules: RuleSet, horizon: int = 3) -> npt.NDArray[np.float64]:
    """(steps, constraints): 1 where a crash followed within ``horizon`` steps and the executed action was
    outside the constraint's allowed set."""
    steps = len(rollout.executed)
    y = np.zeros((steps, len(rules.constraints)), dtype=np.float64)
    if not rollout.crashed:
        return y
    for t in range(max(0, steps - horizon), steps):
        bit = 1 << rollout.executed[t]
        for a, c in enumerate(rules.constraints):
            if not c.allowed_mask & bit:
                y[t, a] = 1.0
    return y


def dataset(rollouts: Sequence[Rollout], rules: RuleSet, horizon: int = 3) -> Dataset:
    xs, ys = [], []
    clamped = clamped_pos = 0
    for r in rollouts:
        if not r.executed:
            continue
        y = labels(r, rules, horizon)
        keep = ~r.clamped
        xs.append(r.counts[keep])
        ys.append(y[keep])
        clamped += int(r.clamped.sum())
        clamped_pos += int(y[r.clamped].sum())
    k = len(rules.formulas)
    X = np.concatenate(xs) if xs else np.zeros((0, k))
    Y = np.concatenate(ys) if ys else np.zeros(0)
    return Dataset(X, Y, clamped, clamped_pos)


# --- the experiment -------------------------------------------------------------------------------------------
def _closed_loop(
    seeds: Sequence[int], rules_path: str | None, duration: int | None, workers: int, mode: str = "guardad"
) -> list[Episode]:
    from services.eval.runner import Job, run_jobs

    half = max(1, math.ceil(len(seeds) / max(workers, 1)))
    jobs = [
        Job(
            "highway-fast-v0",
            "expert:0.1",
            mode,
            tuple(seeds[i : i + half]),
            rules=rules_path,
            duration=duration,
        )
        for i in range(0, len(seeds), half)
    ]
    return list(run_jobs(jobs, workers=workers))


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.eval.weights", description=__doc__.split("\n\n")[0])
    p.add_argument("--train-seeds", type=int, default=20)
    p.add_argument("--test-seeds", type=int, default=20)
    p.add_argument("--test-seed-start", type=int, default=1000, help="first held-out seed (train: 0..N-1)")
    p.add_argument("--duration", type=int, help="episode length in seconds (default: the environment's, 30)")
    p.add_argument(
        "--horizon", type=int, default=3, help="steps before a crash that are labelled (default 3)"
    )
    p.add_argument("--l2", type=float, default=1.0, help="L2 strength towards the hand-set weights")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--out", type=Path, default=Path("results/eval"))
    p.add_argument("--save-rules", type=Path, help="also write the learned rule file here")
    p.add_argument("--no-closed-loop", action="store_true", help="skip the guarded held-out runs")
    args = p.parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    from services.eval.metrics import mcnemar, wilson
    from services.logic.settings import DEFAULT_RULES

    started = time.perf_counter()
    train_seeds = list(range(args.train_seeds))
    test_seeds = list(range(args.test_seed_start, args.test_seed_start + args.test_seeds))
    if set(train_seeds) & set(test_seeds):
        print("weights: training and held-out seeds overlap", file=sys.stderr)
        return 2
    rules = parse_rules(DEFAULT_RULES.read_text(encoding="utf-8"), source=str(DEFAULT_RULES))
    train = collect(train_seeds, duration=args.duration, workers=args.workers)
    test = collect(test_seeds, duration=args.duration, workers=args.workers)
    t_collect = time.perf_counter() - started
    d_train, d_test = dataset(train, rules, args.horizon), dataset(test, rules, args.horizon)
    w0 = hand_weights(rules)
    lo, hi = soft_bounds(rules)
    w1 = fit(d_train.X, d_train.y, w0, center=w0, l2=args.l2, lower=lo, upper=hi)
    text = save_rules(rules, w1)
    parse_rules(text, source="learned.mln")  # must stay valid
    args.out.mkdir(parents=True, exist_ok=True)
    if args.save_rules:
        args.save_rules.write_text(text, encoding="utf-8")
    ll = {
        (name, split): log_likelihood(d.X, d.y, w)
        for name, w in (("hand-set", w0), ("learned", w1))
        for split, d in (("train", d_train), ("test", d_test))
    }
    priors = np.array([f.head is None for f in rules.formulas])

    def evidence(d: Dataset) -> npt.NDArray[np.bool_]:
        """Pairs with some non-prior evidence (a temporal or soft Horn grounding)."""
        return np.asarray(np.abs(d.X[:, ~priors]).sum(axis=1) > 0, dtype=np.bool_)

    ev_train, ev_test = evidence(d_train), evidence(d_test)
    ll_ev = {
        (name, split): (log_likelihood(d.X[ev], d.y[ev], w), int(ev.sum()), int(d.y[ev].sum()))
        for name, w in (("hand-set", w0), ("learned", w1))
        for split, d, ev in (("train", d_train, ev_train), ("test", d_test, ev_test))
    }
    err = max((r.marginal_error for r in (*train, *test)), default=0.0)
    runs: dict[str, list[Episode]] = {}
    if not args.no_closed_loop:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "learned.mln"
            path.write_text(text, encoding="utf-8")
            for label, rp, mode in (
                ("off", None, "off"),
                ("hand", None, "guardad"),
                ("learned", str(path), "guardad"),
            ):
                runs[label] = _closed_loop(test_seeds, rp, args.duration, args.workers, mode)
    elapsed = time.perf_counter() - started
    lines = [
        "# Learned vs hand-set nMLN rule weights",
        "",
        f"`python -m services.eval.weights --train-seeds {args.train_seeds} --test-seeds {args.test_seeds}` "
        f"(highway-fast-v0, noisy expert p=0.1, horizon H={args.horizon}, "
        f"duration {args.duration or 'default (30 s)'}, L2={args.l2:g} towards the hand-set weights, "
        f"soft weights in [{-WEIGHT_LIMIT:g}, {WEIGHT_LIMIT:g}]); "
        f"training seeds 0..{args.train_seeds - 1}, held-out seeds {test_seeds[0]}..{test_seeds[-1]}; "
        f"{elapsed:.0f} s in all ({t_collect:.0f} s collecting, {args.workers} worker(s)).",
        "",
        "## Data",
        "",
        "| split | episodes | crashed | steps | (step, constraint) pairs fitted | positives | clamped pairs "
        "(hard rule, left out) | clamped positives |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for split, rs, d in (("train", train, d_train), ("held-out", test, d_test)):
        lines.append(
            f"| {split} | {len(rs)} | {sum(r.crashed for r in rs)} | {sum(len(r.executed) for r in rs)} | "
            f"{len(d.y)} | {int(d.y.sum())} | {d.clamped} | {d.clamped_positive} |"
        )
    lines += [
        "",
        f"Feature self-check: max |sigmoid(Σ w·f) − engine marginal| over unclamped atoms = {err:.2e}.",
        "",
        "## Log-likelihood of the hindsight labels",
        "",
        "| weights | train LL | train LL / pair | held-out LL | held-out LL / pair |",
        "|---|---|---|---|---|",
    ]
    for name in ("hand-set", "learned"):
        tr, te = ll[(name, "train")], ll[(name, "test")]
        lines.append(
            f"| {name} | {tr:.1f} | {tr / max(len(d_train.y), 1):.4f} | {te:.1f} | "
            f"{te / max(len(d_test.y), 1):.4f} |"
        )
    _, n_tr, p_tr = ll_ev[("hand-set", "train")]
    _, n_te, p_te = ll_ev[("hand-set", "test")]
    lines += [
        "",
        f"Only the pairs with some temporal evidence (a nonzero count of a non-prior formula; train {n_tr} "
        f"pairs, {p_tr} positive; held-out {n_te} pairs, {p_te} positive):",
        "",
        "| weights | train LL / pair | held-out LL / pair |",
        "|---|---|---|",
    ]
    for name in ("hand-set", "learned"):
        tr, te = ll_ev[(name, "train")][0], ll_ev[(name, "test")][0]
        lines.append(f"| {name} | {tr / max(n_tr, 1):.4f} | {te / max(n_te, 1):.4f} |")
    if runs:
        lines += [
            "",
            "## Closed loop on the held-out seeds",
            "",
            "| run | episodes | collisions | rate [Wilson 95%] | McNemar vs hand-set (b = only hand-set crashed, c = only this run, p) | mean speed (m/s) "
            "| intervention rate (per step) |",
            "|---|---|---|---|---|---|---|",
        ]
        hand = [e.crashed for e in runs["hand"]]
        for label, eps in runs.items():
            n = len(eps)
            k = sum(e.crashed for e in eps)
            lo_ci, hi_ci = wilson(k, n)
            b, c, pv = mcnemar(hand, [e.crashed for e in eps]) if len(eps) == len(hand) else (0, 0, 1.0)
            steps = sum(e.steps for e in eps)
            speed = sum(e.mean_speed for e in eps) / max(n, 1)
            inter = sum(e.interventions for e in eps) / max(steps, 1)
            titles = {
                "off": "no guard (off)",
                "hand": "GuardAD n=4, hand-set",
                "learned": "GuardAD n=4, learned",
            }
            lines.append(
                f"| {titles[label]} | {n} | {k} | {k / max(n, 1):.1%} [{lo_ci:.1%}, {hi_ci:.1%}] | "
                f"{'—' if label == 'hand' else f'{b}, {c}, {pv:.3g}'} | {speed:.2f} | {inter:.3f} |"
            )
    lines += [
        "",
        "## Weights",
        "",
        "| line | formula | hand-set | learned | pairs with a nonzero count (train) |",
        "|---|---|---|---|---|",
    ]
    support = (np.abs(d_train.X) > 0).sum(axis=0)
    for k, f in enumerate(rules.formulas):
        if f.hard:
            continue
        body = re.sub(r"^\s*[+-]?[\d.eE+-]+\s+", "", f.text).split("//")[0].strip().replace("|", "\\|")
        lines.append(f"| {f.line} | `{body}` | {w0[k]:g} | {w1[k]:.3g} | {int(support[k])} |")
    lines += [
        "",
        "Hard rules (no weight) are kept as they are. A weight whose formula never had a nonzero count on the "
        "training pairs stays at its hand-set value. The learned rule file (`save_rules`, checked with "
        "`parse_rules`; `--save-rules PATH` writes it) reads:",
        "",
        "```",
        *[line for line in text.splitlines() if not line.startswith("constraint ")],
        "```",
        "",
        "(its constraint declarations are those of the shipped `default.mln`).",
        "",
    ]
    report = args.out / "weights.md"
    report.write_text("\n".join(lines), encoding="utf-8")
    print(report)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
