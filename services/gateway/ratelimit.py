"""Per-tenant token buckets: a sustained rate with a burst allowance."""

from __future__ import annotations

import time
from collections.abc import Callable

from services.core.errors import RateLimited


class TenantRateLimiter:
    def __init__(self, rate: float, burst: int, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.rate, self.burst, self.clock = rate, float(burst), clock
        self._buckets: dict[str, tuple[float, float]] = {}  # tenant -> (tokens, last refill)

    def take(self, tenant: str, cost: int = 1) -> None:
        """Spend ``cost`` tokens or raise :class:`RateLimited`; a rate of 0 means no limit."""
        if self.rate <= 0:
            return
        now = self.clock()
        tokens, last = self._buckets.get(tenant, (self.burst, now))
        tokens = min(self.burst, tokens + (now - last) * self.rate)
        if tokens < cost:
            self._buckets[tenant] = (tokens, now)
            wait = (cost - tokens) / self.rate
            raise RateLimited(
                f"tenant {tenant!r} is over its rate limit of {self.rate:g}/s; retry in {wait:.2f} s",
                retry_after_s=wait,
            )
        self._buckets[tenant] = (tokens - cost, now)
