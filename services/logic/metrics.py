"""Prometheus metrics of the logic-state service."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from services.core.metrics import build_info_gauge


class LogicMetrics:
    """Counters and histograms, registered on the given registry (a private one by default, for tests)."""

    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        reg = registry if registry is not None else CollectorRegistry()
        self.registry = reg
        self.decisions = Counter(
            "guardad_logic_decisions", "Steps decided by the logic, by outcome.", ["outcome"], registry=reg
        )
        self.degraded = Counter(
            "guardad_logic_degraded",
            "Steps decided without history because the store was unreachable.",
            registry=reg,
        )
        self.replays = Counter(
            "guardad_logic_replays", "Identical retries answered from the store.", registry=reg
        )
        self.races = Counter(
            "guardad_logic_races",
            "Optimistic-concurrency retries (another writer appended first).",
            registry=reg,
        )
        self.rejected = Counter(
            "guardad_logic_rejected",
            "Steps refused, by reason (stale, seq_conflict, contended).",
            ["reason"],
            registry=reg,
        )
        self.window_cache = Counter(
            "guardad_logic_window_cache",
            "Steps decided on this process's cached window (hit) or after a store read (miss).",
            ["result"],
            registry=reg,
        )
        self.rules_reloads = Counter(
            "guardad_logic_rules_reloads",
            "Rule reloads (SIGHUP, admin endpoint), by outcome: reloaded, or rejected (the old rules stay).",
            ["outcome"],
            registry=reg,
        )
        self.rules_info = Gauge(
            "guardad_logic_rules_info",
            "1 for the version of the rule set in force (replicas on different rules show up side by side).",
            ["version"],
            registry=reg,
            multiprocess_mode="max",  # several workers: 1 where any worker decides with it
        )
        self.build_info = build_info_gauge(reg)
        self.logic_seconds = Histogram(
            "guardad_logic_seconds",
            "Time to track, ground and infer one step.",
            buckets=(0.0001, 0.0002, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.05),
            registry=reg,
        )
