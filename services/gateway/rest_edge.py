"""The gateway's one ASGI middleware: request metrics, the body-size limit, the trace context, and the hot
route (``POST /v1/guard/check``, :mod:`services.gateway.rest_hot`) answered before the framework's stack.

One layer instead of three wrapped around each other: a decision's request costs one coroutine frame and one
scan of its headers here. The request's span (what :class:`~services.core.tracing.TraceContext` makes for the
other services) is made in the same frame, and only when there is work (tracing on, or a ``traceparent`` to
continue); the size limit of the other routes is
:class:`~services.core.rest.BodySizeLimit`'s, and the hot route enforces the same limit as it reads.
"""

from __future__ import annotations

import time
from typing import Any

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.core import tracing
from services.core.metrics import http_error_reason
from services.core.rest import BodySizeLimit, too_large
from services.gateway.metrics import GatewayMetrics
from services.gateway.rest_hot import PATH, HotCheck


class GatewayEdge:
    """Counts every HTTP request by route template and status (413s and the hot route's included), limits
    request bodies to ``limit`` bytes, continues the caller's trace, and answers the hot route."""

    def __init__(
        self, app: ASGIApp, *, metrics: GatewayMetrics, limit: int, hot: HotCheck | None, hot_route: Any
    ) -> None:
        """``hot_route``: the framework's route of the hot path (it names the request's span and metrics)."""
        self.metrics, self.limit, self.hot, self.hot_route = metrics, limit, hot, hot_route
        self.limited = BodySizeLimit(app, limit)
        # Each (route template, status)'s histogram child, looked up once (route templates and statuses are
        # few; the label lookup takes a lock and builds a key on every call).
        self._latency: dict[tuple[str, int], Any] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.limited.app(scope, receive, send)
            return
        if tracing.enabled() or any(name == b"traceparent" for name, _ in scope["headers"]):
            # The request's span around the same call, in this frame (a middleware of its own would add a
            # coroutine layer that every resumption of the request passes through).
            traceparent, tracestate = tracing.http_trace_context(scope)
            with tracing.http_incoming(scope, traceparent, tracestate) as s:
                status = 500
                try:
                    status = await self._measured(scope, receive, send)
                finally:
                    if s is not None:
                        tracing.http_finished(s, scope, status)
        else:
            await self._measured(scope, receive, send)

    async def _measured(self, scope: Scope, receive: Receive, send: Send) -> int:
        """Answer the request, counted; its response status (500 when none was started)."""
        started = time.perf_counter()
        status = 0

        async def record(message: Message) -> None:
            # Counted before the response leaves: a client that has its answer finds it in /metrics (on any
            # worker), and the latency is to the response's start.
            nonlocal status
            if message["type"] == "http.response.start" and not status:
                status = message["status"]
                self._observe(scope, status, started)
            await send(message)

        try:
            if self.hot is not None and scope["method"] == "POST" and _route_path(scope) == PATH:
                scope["route"] = self.hot_route
                await self._hot(scope, receive, record)
            else:
                await self.limited(scope, receive, record)
        finally:
            if not status:  # no response was started: the server failed it
                status = 500
                self._observe(scope, status, started)
        return status

    def _observe(self, scope: Scope, status: int, started: float) -> None:
        route = scope.get("route")
        path = getattr(route, "path", None) or "unmatched"
        latency = self._latency.get((path, status))
        if latency is None:
            latency = self._latency[path, status] = self.metrics.requests.labels("rest", path, str(status))
        latency.observe(time.perf_counter() - started)
        if status >= 400:
            self.metrics.errors.labels("rest", http_error_reason(status)).inc()

    async def _hot(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Read the body (within the limit) and let the hot handler answer, or the framework after it."""
        assert self.hot is not None
        limit = self.limit
        for name, value in scope["headers"]:
            if name == b"content-length" and value.isdigit() and int(value) > limit:
                await too_large(send, limit)
                return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away before sending its body
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > limit:
                await too_large(send, limit)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body = chunks[0] if len(chunks) == 1 else b"".join(chunks)
        if await self.hot(scope, body, send):
            return
        # The framework answers it (a malformed body: its 400), reading the body already read.
        del scope["route"]
        await self.limited.app(scope, _replay(body, receive), send)


def _route_path(scope: Scope) -> str:
    """The path the router matches (without the root path), as Starlette's ``get_route_path`` makes it."""
    path: str = scope["path"]
    root: str = scope.get("root_path", "")
    if not root or not path.startswith(root):
        return path
    if path == root:
        return ""
    return path[len(root) :] if path[len(root)] == "/" else path


def _replay(body: bytes, receive: Receive) -> Receive:
    """A ``receive`` that hands the body read once more, then waits on the real one (for a disconnect)."""
    sent = False

    async def replay() -> Message:
        nonlocal sent
        if not sent:
            sent = True
            return {"type": "http.request", "body": body, "more_body": False}
        return await receive()

    return replay
