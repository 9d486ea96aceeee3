"""REST plumbing shared by the services: the error handler and the request-size guard."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.core.errors import GuardError, NotReady


def _validation_detail(exc: RequestValidationError) -> list[dict[str, object]]:
    return [
        {"loc": ".".join(str(p) for p in err.get("loc", ()) if p != "body"), "msg": err.get("msg", "")}
        for err in exc.errors()
    ]


def install_error_handlers(app: FastAPI) -> None:
    """One handler for the taxonomy (status from the error class) and one for malformed requests (400)."""

    async def guard_error(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, GuardError)
        return JSONResponse({"error": type(exc).__name__, "detail": exc.message}, status_code=exc.status_code)

    async def invalid_request(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        return JSONResponse(
            {"error": "InvalidInput", "detail": _validation_detail(exc)},
            status_code=400,
        )

    app.add_exception_handler(GuardError, guard_error)
    app.add_exception_handler(RequestValidationError, invalid_request)


def add_health_routes(app: FastAPI, ready: Callable[[], Awaitable[bool]], not_ready: str) -> None:
    """``/health/live`` (the process answers) and ``/health/ready`` (503 with ``not_ready`` until ready)."""

    @app.get("/health/live")
    async def live() -> dict[str, str]:
        return {"status": "live"}

    @app.get("/health/ready")
    async def health_ready() -> dict[str, str]:
        if not await ready():
            raise NotReady(not_ready)
        return {"status": "ready"}


class BodySizeLimit:
    """Rejects request bodies over ``limit`` bytes with 413, before the application reads them."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app, self.limit = app, limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length" and value.isdigit() and int(value) > self.limit:
                await _too_large(send, self.limit)
                return
        received = 0

        async def limited() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise _BodyTooLarge
            return message

        try:
            await self.app(scope, limited, send)
        except _BodyTooLarge:
            await _too_large(send, self.limit)


class _BodyTooLarge(Exception):
    pass


async def _too_large(send: Send, limit: int) -> None:
    body = f'{{"error":"TooLarge","detail":"request body over the {limit}-byte limit"}}'.encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})
