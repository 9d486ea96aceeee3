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
on unchanged to the remote services and the model endpoint. On, spans are recorded by
:class:`~services.core.span_recorder.SpanRecorder` (the OpenTelemetry API's span interface, without the SDK's
per-span cost) and handed to the SDK's OTLP/gRPC batch exporter (the ``tracing`` extra) when an endpoint is
set; without one they are made (and sampled, and propagated) but go nowhere, which is what the benchmark's
"tracing on" measures.
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Mapping
from contextlib import AbstractContextManager, nullcontext
from contextvars import ContextVar
from typing import TYPE_CHECKING, Any

import grpc
from opentelemetry import trace
from opentelemetry.trace import (
    INVALID_SPAN,
    NonRecordingSpan,
    Span,
    SpanContext,
    SpanKind,
    Status,
    StatusCode,
)
from opentelemetry.trace.propagation.tracecontext import TraceContextTextMapPropagator
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from services.core.grpc_errors import MethodInterceptor
from services.core.span_recorder import RecordedSpan, SpanRecorder

if TYPE_CHECKING:
    from opentelemetry.sdk.trace import SpanProcessor

    from services.core.grpc_errors import Context, Handler

log = logging.getLogger("guardad")

INSTRUMENTATION = "guardad"
TRACEPARENT = "traceparent"
TRACESTATE = "tracestate"

_PROPAGATOR = TraceContextTextMapPropagator()  # parses an incoming traceparent / tracestate
_NO_SPAN: AbstractContextManager[None] = nullcontext()
# The current span (a recorded one, or a caller's context with tracing off). Its own context variable rather
# than OpenTelemetry's context: setting it is one ContextVar.set, where attaching an OpenTelemetry context
# copies a dict and sets a variable per span. Only this module reads it (trace_id, inject, grpc_metadata, span).
_CURRENT: ContextVar[Span | None] = ContextVar("guardad_current_span", default=None)
_recorder: SpanRecorder | None = None  # None: tracing off


class TracingSettings(BaseSettings):
    """OpenTelemetry tracing of a GuardAD server process. Environment prefix ``GUARDAD_TRACING_``."""

    model_config = SettingsConfigDict(
        env_prefix="GUARDAD_TRACING_", extra="ignore", frozen=True, use_attribute_docstrings=True
    )

    enabled: bool = False
    """Record spans (services/core/span_recorder.py; exporting them needs the ``tracing`` extra). Off, no spans
    are made, but an incoming W3C ``traceparent`` still becomes the decision's ``trace_id`` and is passed on to
    the services it calls."""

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
    processor: SpanProcessor | None = None
    if settings.otlp_endpoint:
        try:
            from opentelemetry.exporter.otlp.proto.grpc.trace_exporter import OTLPSpanExporter
            from opentelemetry.sdk.trace.export import BatchSpanProcessor
        except ImportError as exc:
            raise RuntimeError(
                "GUARDAD_TRACING_OTLP_ENDPOINT needs the OpenTelemetry SDK and OTLP exporter: "
                "pip install 'guardad[tracing]'"
            ) from exc
        exporter = OTLPSpanExporter(endpoint=settings.otlp_endpoint, insecure=settings.otlp_insecure)
        processor = BatchSpanProcessor(exporter)
    enable(processor, service=service, sample_ratio=settings.sample_ratio)
    log.info("tracing on (service guardad-%s, export %s)", service, settings.otlp_endpoint or "off")


def enable(
    processor: SpanProcessor | None = None, *, service: str = "gateway", sample_ratio: float = 1.0
) -> None:
    """Record spans, each finished one handed to ``processor`` (an SDK span processor: the OTLP batch
    exporter, or a test's in-memory one; None: recorded and dropped). :func:`configure` calls it."""
    global _recorder
    _recorder = SpanRecorder(
        processor, service=f"guardad-{service}", sample_ratio=sample_ratio, instrumentation=INSTRUMENTATION
    )


def shutdown() -> None:
    """Tracing off; flush and stop the span processor (at the server's exit: the last batch goes out)."""
    global _recorder
    recorder, _recorder = _recorder, None
    if recorder is not None:
        recorder.shutdown()


def enabled() -> bool:
    return _recorder is not None


def span(
    name: str, *, kind: SpanKind = SpanKind.INTERNAL, attributes: Mapping[str, Any] | None = None
) -> AbstractContextManager[Span | None]:
    """A child span of the current one, current inside the ``with``; with tracing off, nothing (and None)."""
    recorder = _recorder
    if recorder is None:
        return _NO_SPAN
    return _Current(recorder, name, kind, attributes, _CURRENT.get())


class _Current:
    """A span made current for a ``with`` block and ended after it (an exception marks it failed)."""

    __slots__ = ("_recorder", "_name", "_kind", "_attributes", "_parent", "_span", "_token")

    def __init__(
        self,
        recorder: SpanRecorder,
        name: str,
        kind: SpanKind,
        attributes: Mapping[str, Any] | None,
        parent: Span | None,
    ) -> None:
        self._recorder, self._name, self._kind = recorder, name, kind
        self._attributes, self._parent = attributes, parent

    def __enter__(self) -> Span:
        parent = self._parent
        span: Span
        if isinstance(parent, RecordedSpan):  # a span of this process: its trace, sampled
            span = self._recorder.start_child(self._name, parent, self._kind, self._attributes)
        else:
            span = self._recorder.start_span(
                self._name,
                None if parent is None else parent.get_span_context(),
                self._kind,
                self._attributes,
            )
        self._span = span
        self._token = _CURRENT.set(span)
        return span

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        span = self._span
        if exc is not None:
            span.record_exception(exc)
            span.set_status(Status(StatusCode.ERROR, f"{type(exc).__name__}: {exc}"))
        _CURRENT.reset(self._token)
        span.end()


class _Attached:
    """A caller's span context made current for a ``with`` block (tracing off: no span, the trace id goes
    on)."""

    __slots__ = ("_span", "_token")

    def __init__(self, context: SpanContext) -> None:
        self._span = NonRecordingSpan(context)

    def __enter__(self) -> None:
        self._token = _CURRENT.set(self._span)

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None, tb: object) -> None:
        _CURRENT.reset(self._token)


def current() -> Span:
    """The current span (a non-recording one outside any span)."""
    return _CURRENT.get() or INVALID_SPAN


def trace_id() -> str | None:
    """The current trace's id (32 hex digits), or None outside any trace."""
    current = _CURRENT.get()
    return None if current is None else format(current.get_span_context().trace_id, "032x")


def inject(carrier: dict[str, str] | None = None) -> dict[str, str]:
    """``carrier`` (a new dict by default) with the current span's ``traceparent`` (and ``tracestate``), as
    W3C Trace Context writes them (version 00)."""
    carrier = {} if carrier is None else carrier
    current = _CURRENT.get()
    if current is not None:
        context = current.get_span_context()
        carrier[TRACEPARENT] = f"00-{context.trace_id:032x}-{context.span_id:016x}-{context.trace_flags:02x}"
        if context.trace_state:
            carrier[TRACESTATE] = context.trace_state.to_header()
    return carrier


def grpc_metadata() -> tuple[tuple[str, str], ...] | None:
    """The current context as gRPC call metadata (None outside any trace: a call without metadata)."""
    if _CURRENT.get() is None:
        return None
    return tuple(inject().items())


def incoming(
    name: str, traceparent: str | None, tracestate: str | None = None, **attributes: Any
) -> AbstractContextManager[Span | None]:
    """A server's handling of one request: a SERVER span continuing the caller's trace (tracing on), or
    with tracing off the caller's context made current (so its trace id is the decision's and goes on). A
    malformed ``traceparent`` is ignored (W3C: a new trace)."""
    parent: SpanContext | None = None
    if traceparent is not None:
        carrier = {TRACEPARENT: traceparent}
        if tracestate is not None:
            carrier[TRACESTATE] = tracestate
        parent = trace.get_current_span(_PROPAGATOR.extract(carrier)).get_span_context()
        if not parent.is_valid:
            parent = None
    recorder = _recorder
    if recorder is None:
        return _NO_SPAN if parent is None else _Attached(parent)
    return _Current(
        recorder, name, SpanKind.SERVER, attributes, None if parent is None else NonRecordingSpan(parent)
    )


def record_error(s: Span | None, status: str) -> None:
    """Mark a server span as failed with the response's status (an HTTP status or a gRPC code name)."""
    if s is not None:
        s.set_status(Status(StatusCode.ERROR, status))


def http_trace_context(scope: Scope) -> tuple[str | None, str | None]:
    """The ``traceparent`` and ``tracestate`` headers of an HTTP request's scope (None where absent)."""
    traceparent = tracestate = None
    for key, value in scope["headers"]:
        if key == b"traceparent":
            traceparent = value.decode("latin-1")
        elif key == b"tracestate":
            tracestate = value.decode("latin-1")
    return traceparent, tracestate


def http_incoming(
    scope: Scope, traceparent: str | None, tracestate: str | None
) -> AbstractContextManager[Span | None]:
    """An HTTP request's SERVER span (see :func:`incoming`), named by its method until :func:`http_finished`."""
    method = scope.get("method", "")
    return incoming(method, traceparent, tracestate, **{"http.request.method": method})


def http_finished(s: Span, scope: Scope, status: int) -> None:
    """Name an HTTP request's span ``METHOD /route/template`` once the route is known, with its status."""
    method = scope.get("method", "")
    route = getattr(scope.get("route"), "path", None)
    s.update_name(f"{method} {route}" if route else method)
    if route:
        s.set_attribute("http.route", route)
    s.set_attribute("http.response.status_code", status)
    if status >= 500:
        record_error(s, str(status))


class TraceContext:
    """ASGI middleware: each HTTP request in a span continuing the caller's ``traceparent`` (see :func:`incoming`);
    the span is named ``METHOD /route/template`` once the route is known and carries the response status."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        traceparent, tracestate = http_trace_context(scope)
        if traceparent is None and _recorder is None:  # the common case with tracing off: nothing to do
            await self.app(scope, receive, send)
            return
        with http_incoming(scope, traceparent, tracestate) as s:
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
                http_finished(s, scope, status)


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
            if traceparent is None and _recorder is None:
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
