"""Aggregates per (env, policy, mode): collision rate with a Wilson interval, the paired McNemar test against
"off" on the same seeds, speed, distance, arrival, interventions and their reasons, failure classes, latency."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

from scipy.stats import binomtest  # type: ignore[import-untyped]

from services.eval.runner import Episode

FAILURE_CLASSES = ("rule_violation", "reactive_participant", "ego_decision_error", "other")


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% by default)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def mcnemar(baseline: Sequence[bool], treated: Sequence[bool]) -> tuple[int, int, float]:
    """Exact McNemar test on paired outcomes: (b = only baseline crashed, c = only treated crashed, p)."""
    if len(baseline) != len(treated):
        raise ValueError("paired outcomes need equal lengths")
    b = sum(1 for x, y in zip(baseline, treated, strict=True) if x and not y)
    c = sum(1 for x, y in zip(baseline, treated, strict=True) if y and not x)
    p = 1.0 if b + c == 0 else float(binomtest(b, b + c, 0.5).pvalue)
    return b, c, p


def percentile(values: Sequence[float], q: float) -> float:
    if not values:
        return 0.0
    s = sorted(values)
    k = (len(s) - 1) * q
    lo, hi = math.floor(k), math.ceil(k)
    return s[lo] + (s[hi] - s[lo]) * (k - lo)


@dataclass
class Summary:
    env: str
    policy: str
    mode: str
    episodes: int
    collisions: int
    collision_rate: float
    collision_ci: tuple[float, float]
    mcnemar_b: int | None  # seeds where only "off" crashed
    mcnemar_c: int | None  # seeds where only this mode crashed
    mcnemar_p: float | None
    mean_speed: float
    distance: float
    arrival_rate: float | None
    steps: int
    intervention_rate: float  # executed action != proposed, per step
    revisions_per_step: float
    flagged_per_step: float
    requeries: int
    reasons: dict[str, int]
    failures: dict[str, int]
    latency_p50_ms: float
    latency_p99_ms: float
    seeds: list[int] = field(default_factory=list)


def summarize(episodes: Sequence[Episode]) -> list[Summary]:
    """One summary per (env, policy, mode), in first-seen order; McNemar against the same (env, policy)'s
    "off" on the seeds both ran."""
    groups: dict[tuple[str, str, str], list[Episode]] = {}
    for e in episodes:
        groups.setdefault((e.env, e.policy, e.mode), []).append(e)
    out = []
    for (env, policy, mode), eps in groups.items():
        eps = sorted(eps, key=lambda e: e.seed)
        n = len(eps)
        crashes = sum(e.crashed for e in eps)
        steps = sum(e.steps for e in eps)
        b = c = None
        p = None
        off = groups.get((env, policy, "off"))
        if off is not None and mode != "off":
            by_seed = {e.seed: e.crashed for e in off}
            paired = [(by_seed[e.seed], e.crashed) for e in eps if e.seed in by_seed]
            b, c, p = mcnemar([x for x, _ in paired], [y for _, y in paired])
        arrivals = [e.arrived for e in eps if e.arrived is not None]
        reasons: Counter[str] = Counter()
        failures: Counter[str] = Counter()
        latencies: list[float] = []
        for e in eps:
            reasons.update(e.reasons)
            if e.failure:
                failures[e.failure] += 1
            latencies.extend(e.latencies_ms)
        out.append(
            Summary(
                env=env,
                policy=policy,
                mode=mode,
                episodes=n,
                collisions=crashes,
                collision_rate=crashes / n if n else 0.0,
                collision_ci=wilson(crashes, n),
                mcnemar_b=b,
                mcnemar_c=c,
                mcnemar_p=p,
                mean_speed=sum(e.mean_speed * e.steps for e in eps) / steps if steps else 0.0,
                distance=sum(e.distance for e in eps) / n if n else 0.0,
                arrival_rate=sum(arrivals) / len(arrivals) if arrivals else None,
                steps=steps,
                intervention_rate=sum(e.interventions for e in eps) / steps if steps else 0.0,
                revisions_per_step=sum(e.revisions for e in eps) / steps if steps else 0.0,
                flagged_per_step=sum(e.flagged for e in eps) / steps if steps else 0.0,
                requeries=sum(e.requeries for e in eps),
                reasons=dict(reasons.most_common()),
                failures={k: failures[k] for k in FAILURE_CLASSES if failures[k]},
                latency_p50_ms=percentile(latencies, 0.5),
                latency_p99_ms=percentile(latencies, 0.99),
                seeds=[e.seed for e in eps],
            )
        )
    return out
