"""A gRPC server interceptor that counts the calls reaching the server: how tests prove a client sent a request
once (a too-large step is never retried) or twice (a rate limit is retried after its RetryInfo)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Awaitable, Callable
from typing import Any

import grpc


class Calls(grpc.aio.ServerInterceptor):
    """Counts the calls that reach the server, by method name."""

    def __init__(self) -> None:
        self.count: Counter[str] = Counter()

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Any]],
        details: grpc.HandlerCallDetails,
    ) -> Any:
        self.count[details.method.rsplit("/", 1)[-1]] += 1
        return await continuation(details)
