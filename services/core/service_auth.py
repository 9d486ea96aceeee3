"""Service-to-service auth: the internal services (logic, perception, revision served alone) answer only callers
that present the shared service token, the gateway; the tenant in a request is then the gateway's word.

The token comes from a file (a Kubernetes Secret): ``GUARDAD_SERVICE_TOKEN_FILE`` on an internal service,
``GUARDAD_GATEWAY_SERVICE_TOKEN_FILE`` on the gateway, which sends it as the ``x-guardad-service-token``
metadata (gRPC) or header (REST) of every call. A call without it, or with another, is refused
(UNAUTHENTICATED / 401) before any of its fields is read. Health (``/health/*``, the gRPC health service) and
``/metrics`` stay open, for probes and scrapes. Mutual TLS (``GUARDAD_TLS_CLIENT_CA_FILE``) adds that only
holders of a certificate the internal CA signed can connect at all.
"""

from __future__ import annotations

import hmac
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import grpc
import grpc.aio
from starlette.types import ASGIApp, Receive, Scope, Send

from services.core.errors import InvalidInput, Unauthenticated
from services.core.grpc_errors import MethodInterceptor, abort

if TYPE_CHECKING:
    from fastapi import FastAPI

    from services.core.grpc_errors import Context, Handler
    from services.core.settings import ServerSettings

#: The metadata key (gRPC) and header (REST) that carries the token.
TOKEN_HEADER = "x-guardad-service-token"

_OPEN_GRPC = ("/grpc.health.v1.Health/",)
_OPEN_REST = ("/health/", "/metrics")


def read_token(path: Path) -> str:
    """The token in ``path`` (surrounding whitespace dropped); refuses an empty or unreadable file."""
    try:
        token = path.read_text(encoding="utf-8").strip()
    except OSError as exc:
        raise InvalidInput(f"service token: cannot read {path}: {exc.strerror}") from exc
    if not token:
        raise InvalidInput(f"service token: {path} is empty")
    return token


def _matches(token: str, presented: str | bytes | None) -> bool:
    if presented is None:
        return False
    value = presented.encode() if isinstance(presented, str) else presented
    return hmac.compare_digest(value, token.encode())


class ServiceTokenInterceptor(MethodInterceptor):
    """Refuses gRPC calls without the service token (health excepted)."""

    def __init__(self, token: str) -> None:
        super().__init__()
        self.token = token

    def wrap(self, handler: Handler, method: str) -> Handler:
        if method.startswith(_OPEN_GRPC):
            return handler
        token = self.token

        async def check(context: Context) -> None:
            presented = dict(context.invocation_metadata() or ()).get(TOKEN_HEADER)
            if not _matches(token, presented):
                await abort(context, Unauthenticated("this service answers the gateway only (service token)"))

        if handler.unary_unary is not None:
            inner: Callable[..., Awaitable[Any]] = handler.unary_unary

            async def unary(request: Any, context: Context) -> Any:
                await check(context)
                return await inner(request, context)

            return handler._replace(unary_unary=unary)  # type: ignore[attr-defined,no-any-return]
        if handler.stream_stream is not None:  # reflection
            streams: Callable[..., AsyncIterator[Any]] = handler.stream_stream  # type: ignore[assignment]  # aio

            async def stream(requests: Any, context: Context) -> AsyncIterator[Any]:
                await check(context)
                async for response in streams(requests, context):
                    yield response

            return handler._replace(stream_stream=stream)  # type: ignore[attr-defined,no-any-return]
        raise AssertionError(f"{method}: an internal service has no such method kind")


class ServiceTokenMiddleware:
    """Refuses REST requests without the service token (health and metrics excepted), with 401."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app, self.token = app, token

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or str(scope.get("path", "")).startswith(_OPEN_REST):
            await self.app(scope, receive, send)
            return
        presented = dict(scope.get("headers", ())).get(TOKEN_HEADER.encode())
        if _matches(self.token, presented):
            await self.app(scope, receive, send)
            return
        body = b'{"error":"Unauthenticated","detail":"this service answers the gateway only (service token)"}'
        await send(
            {
                "type": "http.response.start",
                "status": 401,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})


class _TokenClientInterceptor(grpc.aio.UnaryUnaryClientInterceptor):
    def __init__(self, token: str) -> None:
        self.token = token

    async def intercept_unary_unary(
        self, continuation: Callable[[grpc.aio.ClientCallDetails, Any], Any], details: Any, request: Any
    ) -> Any:
        metadata = grpc.aio.Metadata(*(details.metadata or ()))
        metadata.add(TOKEN_HEADER, self.token)
        return await continuation(details._replace(metadata=metadata), request)


def client_interceptors(token: str | None) -> list[grpc.aio.ClientInterceptor]:
    """The interceptors that make a client channel send ``token`` with every call (none without one)."""
    return [] if token is None else [_TokenClientInterceptor(token)]


def service_token(server: ServerSettings) -> str | None:
    """The token an internal service requires (``GUARDAD_SERVICE_TOKEN_FILE``), or None: no token asked."""
    return read_token(server.service_token_file) if server.service_token_file is not None else None


def require_service_token(app: FastAPI, server: ServerSettings) -> None:
    """Make an internal service's REST app refuse requests without the service token, when one is set
    (outermost: before the body is read)."""
    token = service_token(server)
    if token is not None:
        app.add_middleware(ServiceTokenMiddleware, token=token)
