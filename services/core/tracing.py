"""Tracing: W3C trace context (``traceparent``) in and out of every hop, OpenTelemetry spans per stage.

- **In**: every REST app (:class:`TraceContext`, ASGI middleware) and gRPC server (:class:`TraceInterceptor`)
  continue the caller's trace from its ``traceparent`` header / metadata.
- **Out**: the gateway's calls to remote services (:func:`grpc_metadata`) and the revision's calls to the model
  endpoint (:func:`inject`) carry the current context on.
- **Spans**: the request's SERVER span (the decision's: it carries its outline), and :func:`span` around each
  stage: perception, logic, store.read / store.append / store.replace, revision, model.call (and a batch's
  ``decision`` per step). The README's Tracing section draws the tree.
- **The decision's trace id** (:func:`trace_id`): the current trace's id, so a decision, its audit record and
  its spans are found by one id.

Off by default (:class:`TracingSettings`): no span is made, each would-be span costs a flag check, and an
incoming ``traceparent`` is still honoured — its trace id becomes the decision's ``trace_id`` and it is passed
on unchanged to the remote services and the model endpoint. On, spans are recorded with the OpenTelemetry
SDK (the ``tracing`` extra) and exported over OTLP/gRPC when an endpoint is set; without one they are made
(and sampled, and propagated) but go nowhere, which is what the benchmark's "tracing on" measures.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Mapping
from contextlib import AbstractContextManager, nullcontext
from typing import TYPE_CHECKING, Any

import grpc
from opentelemetry import context as otel_context
from opentelemetry import trace
from opentelemetry.trace import Span, SpanKind, Status, StatusCode, Tracer
from opentelemetry.trace.propagation.tracecontext import TraceContextTextMapPropagator
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.core.grpc_errors import MethodInterceptor

if TYPE_CHECKING:
    from opentelemetry.sdk.trace import TracerProvider

    from services.core.grpc_errors import Context, Handler

log = logging.getLogger("guardad")

INSTRUMENTATION = "guardad"
TRACEPARENT = "traceparent"
TRACESTATE = "tracestate"

_PROPAGATOR = TraceContextTextMapPropagator()
_NO_SPAN: AbstractContextManager[None] = nullcontext()
_tracer: Tracer | None = None  # None: tracing off
_provider: TracerProvider | None = None  # the one configure() made (shut down by shutdown())


class TracingSettings(BaseSettings):
    """OpenTelemetry tracing of a GuardAD server process. Environment prefix ``GUARDAD_TRACING_``."""

    model_config = SettingsConfigDict(
        env_prefix="GUARDAD_TRACING_", extra="ignore", frozen=True, use_attribute_docstrings=True
    )

    enabled: bool = False
    """Record spans (OpenTelemetry SDK, the ``tracing`` extra). Off, no spans are made, but an incoming W3C
    ``traceparent`` still becomes the decision's ``trace_id`` and is passed on to the services it calls."""

    otlp_endpoint: str | None = None
    """OTLP/gRPC collector to export the spans to in batches (e.g. ``http://otel-collector:4317``); unset, the
    spans are recorded and propagated but not exported. Only with ``enabled``."""

    otlp_insecure: bool = True
    """Plaintext to the collector (set false for TLS with the system's CA bundle)."""

    sample_ratio: float = Field(default=1.0, ge=0.0, le=1.0)
    """Fraction of new traces sampled (a caller's sampled flag is followed: parent-based)."""


def configure(settings: TracingSettings | None = None, *, service: str = "gateway") -> None:
    """Set this process's tracing up from ``settings`` (the environment by default); a no-op when disabled."""
    settings = settings or TracingSettings()
    if not settings.enabled:
        return
    try:
        from opentelemetry.sdk.resources import Resource
        from opentelemetry.sdk.trace import TracerProvider
        from opentelemetry.sdk.trace.sampling import ALWAYS_ON, ParentBased, TraceIdRatioBased
    except ImportError as exc:
        raise RuntimeError(
            "GUARDAD_TRACING_ENABLED needs the OpenTelemetry SDK: pip install 'guardad[tracing]'"
        ) from exc
    ratio = settings.sample_ratio
    provider = TracerProvider(
        resource=Resource.create({"service.name": f"guardad-{service}"}),
        # ALWAYS_ON is TraceIdRatioBased(1.0) without the per-span arithmetic.
        sampler=ParentBased(ALWAYS_ON if ratio >= 1.0 else TraceIdRatioBased(ratio)),
    )
    if settings.otlp_endpoint:
        from opentelemetry.exporter.otlp.proto.grpc.trace_exporter import OTLPSpanExporter
        from opentelemetry.sdk.trace.export import BatchSpanProcessor

        exporter = OTLPSpanExporter(endpoint=settings.otlp_endpoint, insecure=settings.otlp_insecure)
        provider.add_span_processor(BatchSpanProcessor(exporter))
    global _provider
    _provider = provider
    use_provider(provider)
    log.info("tracing on (service guardad-%s, export %s)", service, settings.otlp_endpoint or "off")


def use_provider(provider: TracerProvider | trace.TracerProvider | None) -> None:
    """Record spans with ``provider`` (None: tracing off). :func:`configure` calls it; tests give theirs."""
    global _tracer
    _tracer = None if provider is None else provider.get_tracer(INSTRUMENTATION)


def shutdown() -> None:
    """Flush and stop what :func:`configure` set up (at the server's exit)."""
    global _provider
    provider, _provider = _provider, None
    if provider is not None:
        use_provider(None)
        provider.shutdown()


def enabled() -> bool:
    return _tracer is not None


def span(
    name: str, *, kind: SpanKind = SpanKind.INTERNAL, attributes: Mapping[str, Any] | None = None
) -> AbstractContextManager[Span | None]:
    """A child span of the current one, current inside the ``with``; with tracing off, nothing (and None)."""
    tracer = _tracer
    if tracer is None:
        return _NO_SPAN
    return _Current(tracer, name, kind, attributes, None)


class _Current:
    """A span made current for a ``with`` block and ended after it (an exception marks it failed): what the
    SDK's ``start_as_current_span`` does, without its two generator-based context managers per span."""

    __slots__ = ("_tracer", "_name", "_kind", "_attributes", "_parent", "_span", "_token")

    def __init__(
        self,
        tracer: Tracer,
        name: str,
        kind: SpanKind,
        attributes: Mapping[str, Any] | None,
        parent: otel_context.Context | None,
    ) -> None:
        self._tracer, self._name, self._kind = tracer, name, kind
        self._attributes, self._parent = attributes, parent

    def __enter__(self) -> Span:
        span = self._tracer.start_span(
            self._name, context=self._parent, kind=self._kind, attributes=self._attributes
        )
        self._span = span
        self._token = otel_context.attach(trace.set_span_in_context(span, self._parent))
        return span

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        span = self._span
        if exc is not None:
            span.record_exception(exc)
            span.set_status(Status(StatusCode.ERROR, f"{type(exc).__name__}: {exc}"))
        otel_context.detach(self._token)
        span.end()


class _Attached:
    """A caller's context made current for a ``with`` block (tracing off: no span, the trace id goes on)."""

    __slots__ = ("_context", "_token")

    def __init__(self, context: otel_context.Context) -> None:
        self._context = context

    def __enter__(self) -> None:
        self._token = otel_context.attach(self._context)

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        otel_context.detach(self._token)


def current() -> Span:
    """The current span (a non-recording one outside any span)."""
    return trace.get_current_span()


def trace_id() -> str | None:
    """The current trace's id (32 hex digits), or None outside any trace."""
    context = trace.get_current_span().get_span_context()
    return format(context.trace_id, "032x") if context.is_valid else None


def inject(carrier: dict[str, str] | None = None) -> dict[str, str]:
    """``carrier`` (a new dict by default) with the current context's ``traceparent`` (and ``tracestate``)."""
    carrier = {} if carrier is None else carrier
    if trace.get_current_span().get_span_context().is_valid:
        _PROPAGATOR.inject(carrier)
    return carrier


def grpc_metadata() -> tuple[tuple[str, str], ...] | None:
    """The current context as gRPC call metadata (None outside any trace: a call without metadata)."""
    if not trace.get_current_span().get_span_context().is_valid:
        return None
    return tuple(inject().items())


def incoming(
    name: str, traceparent: str | None, tracestate: str | None = None, **attributes: Any
) -> AbstractContextManager[Span | None]:
    """A server's handling of one request: a SERVER span continuing the caller's trace (tracing on), or
    with tracing off the caller's context made current (so its trace id is the decision's and goes on)."""
    parent = None
    if traceparent is not None:
        carrier = {TRACEPARENT: traceparent}
        if tracestate is not None:
            carrier[TRACESTATE] = tracestate
        parent = _PROPAGATOR.extract(carrier)
    tracer = _tracer
    if tracer is None:
        return _NO_SPAN if parent is None else _Attached(parent)
    return _Current(tracer, name, SpanKind.SERVER, attributes, parent)


def record_error(s: Span | None, status: str) -> None:
    """Mark a server span as failed with the response's status (an HTTP status or a gRPC code name)."""
    if s is not None:
        s.set_status(Status(StatusCode.ERROR, status))


class TraceContext:
    """ASGI middleware: each HTTP request in a span continuing the caller's ``traceparent`` (see :func:`incoming`);
    the span is named ``METHOD /route/template`` once the route is known and carries the response status."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        traceparent = tracestate = None
        for key, value in scope["headers"]:
            if key == b"traceparent":
                traceparent = value.decode("latin-1")
            elif key == b"tracestate":
                tracestate = value.decode("latin-1")
        if traceparent is None and _tracer is None:  # the common case with tracing off: nothing to do
            await self.app(scope, receive, send)
            return
        method = scope.get("method", "")
        with incoming(method, traceparent, tracestate, **{"http.request.method": method}) as s:
            if s is None:
                await self.app(scope, receive, send)
                return
            status = 500

            async def record(message: Message) -> None:
                nonlocal status
                if message["type"] == "http.response.start":
                    status = message["status"]
                await send(message)

            try:
                await self.app(scope, receive, record)
            finally:
                route = getattr(scope.get("route"), "path", None)
                s.update_name(f"{method} {route}" if route else method)
                if route:
                    s.set_attribute("http.route", route)
                s.set_attribute("http.response.status_code", status)
                if status >= 500:
                    record_error(s, str(status))


def metadata_value(metadata: Any, key: str) -> str | None:
    """The value of ``key`` in gRPC invocation metadata (pairs of key and str or bytes), or None."""
    for k, v in metadata or ():
        if k == key:
            return v if isinstance(v, str) else v.decode("latin-1")
    return None


class TraceInterceptor(MethodInterceptor):
    """gRPC server interceptor: each unary call in a SERVER span named by its full method, continuing the
    caller's ``traceparent`` metadata. Streaming responses are passed through (the gateway's StreamSession
    continues the stream's trace step by step, with :func:`incoming`)."""

    def wrap(self, handler: Handler, full_method: str) -> Handler:
        behavior: Callable[..., Awaitable[Any]] | None = handler.unary_unary or handler.stream_unary
        if behavior is None:
            return handler
        name = full_method.lstrip("/")

        async def traced(request: Any, context: Context) -> Any:
            metadata = context.invocation_metadata()
            traceparent = metadata_value(metadata, TRACEPARENT)
            if traceparent is None and _tracer is None:
                return await behavior(request, context)
            with incoming(
                name, traceparent, metadata_value(metadata, TRACESTATE), **{"rpc.method": name}
            ) as s:
                try:
                    return await behavior(request, context)
                finally:
                    code = context.code()
                    if isinstance(code, grpc.StatusCode) and code is not grpc.StatusCode.OK:
                        record_error(s, code.name)

        field = "unary_unary" if handler.unary_unary is not None else "stream_unary"
        return handler._replace(**{field: traced})  # type: ignore[attr-defined,no-any-return]  # a namedtuple
