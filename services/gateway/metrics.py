"""Prometheus metrics of the gateway (one registry per app, shared with the cores it composes)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Histogram

from services.core.health import dependency_up_gauge
from services.core.metrics import build_info_gauge

_LATENCY_BUCKETS = (0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0)


class GatewayMetrics:
    def __init__(self, registry: CollectorRegistry | None = None) -> None:
        reg = registry if registry is not None else CollectorRegistry()
        self.registry = reg
        self.requests = Histogram(
            "guardad_request_seconds",
            "Request latency by transport, method and status.",
            ["transport", "method", "status"],
            buckets=_LATENCY_BUCKETS,
            registry=reg,
        )
        self.stage = Histogram(
            "guardad_stage_seconds",
            "Per-stage latency of a decision (perception, logic, revision, total).",
            ["stage"],
            buckets=_LATENCY_BUCKETS,
            registry=reg,
        )
        self.decisions = Counter(
            "guardad_decisions", "Decisions by outcome (ok, violation).", ["outcome"], registry=reg
        )
        self.violations = Counter(
            "guardad_violations", "Violated constraints, by constraint.", ["constraint"], registry=reg
        )
        self.revisions = Counter(
            "guardad_revisions",
            "Revised decisions, by the strategy that produced the action.",
            ["strategy"],
            registry=reg,
        )
        self.fallbacks = Counter(
            "guardad_fallbacks",
            "Revisions that fell back to a guaranteed-safe action, by reason.",
            ["reason"],
            registry=reg,
        )
        self.degraded = Counter("guardad_degraded", "Decisions made without session history.", registry=reg)
        self.errors = Counter(
            "guardad_errors",
            "Failed requests (and failed steps of a batch or stream), by transport (rest, grpc) and error: the "
            "error table's reason (INVALID_INPUT, UNAUTHENTICATED, NOT_READY, ...), the same over both.",
            ["transport", "error"],
            registry=reg,
        )
        self.commit_failures = Counter(
            "guardad_commit_failures",
            "Revised decisions that could not be stored over the logic's (by the error table's reason); the "
            "step was answered with the revised action, and a retry of it gets the logic's (also safe).",
            ["reason"],
            registry=reg,
        )
        self.dependency_up = dependency_up_gauge(reg)
        self.build_info = build_info_gauge(reg)
        self.inspector_failures = Counter(
            "guardad_inspector_failures",
            "Decisions the inspector could not record (error, queue_full); the checks were answered.",
            ["reason"],
            registry=reg,
        )
