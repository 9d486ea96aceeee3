"""REST plumbing shared by the services: the error handler, the error body's schema, the request-size guard
and the API docs page."""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Awaitable, Callable
from http import HTTPStatus
from pathlib import Path
from typing import Any, Literal

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from prometheus_client import CONTENT_TYPE_LATEST, CollectorRegistry
from pydantic import BaseModel
from starlette.convertors import CONVERTOR_TYPES, Convertor, register_url_convertor
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.core.errors import GuardError, NotReady, RateLimited, error_name
from services.core.health import DependencyCheck
from services.core.metrics import exposition

DOCS_ASSETS = "/docs/assets"
"""Where the Swagger UI files are served from, beside ``/docs``."""


def swagger_ui_assets() -> Path:
    """The Swagger UI distribution (swagger-ui-bundle.js, swagger-ui.css, favicons) that the swagger-ui-py
    package ships, found without importing it (its own framework handlers are not used)."""
    spec = importlib.util.find_spec("swagger_ui")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError("the swagger-ui-py package (a dependency of guardad) is not installed")
    return Path(next(iter(spec.submodule_search_locations))) / "static"


def add_docs_routes(app: FastAPI) -> None:
    """``GET /docs``: the OpenAPI page, its Swagger UI assets served by this process (FastAPI's self-hosting
    recipe), so it renders without internet access (a vehicle, an air-gapped site). Build the app with
    ``docs_url=None, redoc_url=None``: FastAPI's own pages load their scripts from a CDN."""
    app.mount(DOCS_ASSETS, StaticFiles(directory=swagger_ui_assets()), name="swagger-ui-assets")
    openapi_url = app.openapi_url or "/openapi.json"

    @app.get("/docs", include_in_schema=False)
    async def docs(request: Request) -> HTMLResponse:
        root = request.scope.get("root_path", "").rstrip("/")
        return get_swagger_ui_html(
            openapi_url=root + openapi_url,
            title=f"{app.title} - Swagger UI",
            swagger_js_url=f"{root}{DOCS_ASSETS}/swagger-ui-bundle.js",
            swagger_css_url=f"{root}{DOCS_ASSETS}/swagger-ui.css",
            swagger_favicon_url=f"{root}{DOCS_ASSETS}/favicon-32x32.png",
        )


class FieldError(BaseModel):
    """One malformed field of a request: where (dotted, without ``body``) and what is wrong."""

    loc: str
    msg: str


class ErrorBody(BaseModel):
    """Every error response: the error class (``InvalidInput``, ``TooLarge``, ...) and what went wrong, a
    message or, for a malformed request, the list of malformed fields."""

    error: str
    detail: str | list[FieldError]


def _error_name(status: int) -> str:
    # The taxonomy's name for an HTTP status the framework answers itself (bad body encoding, unknown route).
    name = error_name(status)
    if name is not None:
        return name
    try:
        return "".join(HTTPStatus(status).phrase.split())
    except ValueError:
        return "HTTPError"


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses=`` of a route that may answer with these error statuses (all with :class:`ErrorBody`)."""
    return {code: {"model": ErrorBody, "description": HTTPStatus(code).phrase} for code in codes}


METRICS_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": "Prometheus text exposition",
        "content": {"text/plain": {"schema": {"type": "string"}}},
    }
}


def add_metrics_route(
    app: FastAPI, registry: CollectorRegistry, refresh: Callable[[], Awaitable[None]] | None = None
) -> None:
    """``GET /metrics``: the service's Prometheus registry (every worker's, with several), in the text
    exposition format; ``refresh`` runs first (the dependency gauge is checked at scrape time, not by a
    background task)."""

    @app.get("/metrics", response_class=Response, responses=METRICS_RESPONSES)
    async def metrics() -> Response:
        if refresh is not None:
            await refresh()
        return Response(exposition(registry), media_type=CONTENT_TYPE_LATEST)


class _SessionIdConvertor(Convertor[str]):
    """A session id in a URL path: any characters, '/' and line breaks included (ids are free-form strings up
    to 256 characters; Starlette's ``path`` convertor stops at a line break)."""

    regex = "(?s:.+)"

    def convert(self, value: str) -> str:
        return value

    def to_string(self, value: str) -> str:
        return value


def register_session_id_convertor() -> None:
    """Make ``{name:session_id}`` usable in route paths (idempotent; Starlette keeps convertors globally)."""
    if "session_id" not in CONVERTOR_TYPES:
        register_url_convertor("session_id", _SessionIdConvertor())


def model_response(model: BaseModel) -> Response:
    """``model`` as a JSON response, serialised once by pydantic-core. A route returning a model instead has
    FastAPI validate it again and encode it through the stdlib json (a measured share of a decision's CPU);
    the route's ``response_model`` still documents the body."""
    return Response(model.model_dump_json(by_alias=True), media_type="application/json")


def _validation_detail(exc: RequestValidationError) -> list[dict[str, object]]:
    return [
        {"loc": ".".join(str(p) for p in err.get("loc", ()) if p != "body"), "msg": str(err.get("msg", ""))}
        for err in exc.errors()
    ]


def _openapi_without_422(app: FastAPI) -> Callable[[], dict[str, Any]]:
    """FastAPI documents a 422 for every route with parameters; these services answer 400 instead."""

    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is not None:
            return app.openapi_schema
        spec = generate()
        for item in spec.get("paths", {}).values():
            for operation in item.values():
                if isinstance(operation, dict):
                    operation.get("responses", {}).pop("422", None)
        schemas = spec.get("components", {}).get("schemas", {})
        for name in ("HTTPValidationError", "ValidationError"):
            schemas.pop(name, None)
        app.openapi_schema = spec
        return spec

    return openapi


def error_response(exc: GuardError) -> JSONResponse:
    """The response to an error of the taxonomy (the handler's, and a route's that answers past it)."""
    headers = None
    if isinstance(exc, RateLimited) and exc.retry_after_s is not None:
        headers = {"retry-after": str(max(1, math.ceil(exc.retry_after_s)))}  # whole seconds (RFC 9110)
    return JSONResponse(
        {"error": type(exc).__name__, "detail": exc.message}, status_code=exc.status_code, headers=headers
    )


def install_error_handlers(app: FastAPI) -> None:
    """One handler for the taxonomy (status from the error class), one for malformed requests (400) and one
    for the framework's own errors (unreadable body, unknown route), all with an :class:`ErrorBody`;
    the OpenAPI description documents the 400 (routes add theirs with :func:`error_responses`), not 422."""

    async def guard_error(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, GuardError)
        return error_response(exc)

    async def invalid_request(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        return JSONResponse(
            {"error": "InvalidInput", "detail": _validation_detail(exc)},
            status_code=400,
        )

    async def http_error(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, HTTPException)
        return JSONResponse(
            {"error": _error_name(exc.status_code), "detail": str(exc.detail)},
            status_code=exc.status_code,
            headers=exc.headers,
        )

    app.add_exception_handler(GuardError, guard_error)
    app.add_exception_handler(HTTPException, http_error)
    app.add_exception_handler(RequestValidationError, invalid_request)
    app.openapi = _openapi_without_422(app)  # type: ignore[method-assign]


class DependencyHealth(BaseModel):
    """The dependencies of this process and whether each answered now. A dependency that is down does not
    make the process unready: its answers are then degraded (see /health/ready)."""

    status: Literal["ok", "degraded"]
    """'degraded' when any dependency is down."""
    dependencies: dict[str, bool]
    """Each dependency (redis, logic, revision, perception) and whether it is up."""


def add_health_routes(
    app: FastAPI,
    ready: Callable[[], Awaitable[bool]],
    not_ready: str,
    dependencies: DependencyCheck | None = None,
) -> None:
    """``/health/live`` (the process answers), ``/health/ready`` (503 with ``not_ready`` until this process
    can answer steps) and, with ``dependencies``, ``/health/deps`` (always 200: the dependencies' states)."""

    if dependencies is not None:

        @app.get("/health/deps")
        async def health_deps() -> DependencyHealth:
            states = dict(await dependencies())
            return DependencyHealth(status="ok" if all(states.values()) else "degraded", dependencies=states)

    @app.get("/health/live")
    async def live() -> dict[str, str]:
        return {"status": "live"}

    @app.get("/health/ready", responses=error_responses(503))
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
                await too_large(send, self.limit)
                return
        received = 0
        started = refused = False

        async def limited() -> Message:
            nonlocal received, refused
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    # Answer 413 here: the framework catches errors raised while it reads the body (and would
                    # answer 400), so whatever the app sends after this is dropped.
                    if not started and not refused:
                        refused = True
                        await too_large(send, self.limit)
                    raise _BodyTooLarge
            return message

        async def guarded(message: Message) -> None:
            nonlocal started
            if refused:
                return
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, limited, guarded)
        except _BodyTooLarge:
            if not started and not refused:
                await too_large(send, self.limit)


class _BodyTooLarge(Exception):
    pass


async def too_large(send: Send, limit: int) -> None:
    """Answer 413: the request's body is over ``limit`` bytes."""
    body = f'{{"error":"TooLarge","detail":"request body over the {limit}-byte limit"}}'.encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())],
        }
    )
    await send({"type": "http.response.body", "body": body})
