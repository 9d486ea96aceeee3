"""Dependency health, apart from readiness.

Readiness (``/health/ready``, gRPC health) says whether this process can answer a step; a service it depends
on being down (Redis, a remote part) may only make the answers degraded, so it is reported here instead:
``/health/deps`` and the ``guardad_dependency_up{dependency}`` gauge, both refreshed by each check.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable, Mapping

from prometheus_client import CollectorRegistry, Gauge

DependencyStates = Mapping[str, bool]


def dependency_up_gauge(registry: CollectorRegistry) -> Gauge:
    """``guardad_dependency_up{dependency}`` on ``registry`` (once per registry)."""
    return Gauge(
        "guardad_dependency_up",
        "1 when a dependency (redis, a remote logic/revision/perception service) answered its last check, "
        "else 0; refreshed at each scrape and /health/deps call.",
        ["dependency"],
        registry=registry,
        multiprocess_mode="mostrecent",  # several workers: the state the last check saw
    )


class DependencyCheck:
    """Checks the dependencies (``check``) and records the outcome on the gauge."""

    def __init__(self, check: Callable[[], Awaitable[DependencyStates]], gauge: Gauge) -> None:
        self._check = check
        self._gauge = gauge

    async def __call__(self) -> DependencyStates:
        states = await self._check()
        for name, up in states.items():
            self._gauge.labels(name).set(1.0 if up else 0.0)
        return states

    async def refresh(self) -> None:
        await self()
