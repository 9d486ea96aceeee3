"""A lean span recorder behind the OpenTelemetry API: what the SDK's tracer does on the hot path, at a fraction
of its cost.

The SDK's ``Tracer.start_span`` and ``Span.end`` cost 11–15 µs a span in a tight loop here and 55–65 µs in a
loaded server (the sampler call, attribute cleaning into a ``BoundedAttributes``, a lock per span, the span
processor chain), a quarter of a REST decision's CPU with 3–4 spans. This recorder keeps the same semantics
where they show: W3C ids (128-bit trace, 64-bit span), parent-based sampling with a trace-id ratio for new
traces (the SDK's ``ParentBased(TraceIdRatioBased(r))``), the parent's ``tracestate`` carried on, attributes,
events, the status and ``record_exception``. A recorded span is plain slots; only at its end, and only when a
span processor is attached (export on, or a test's in-memory exporter), is it turned into the SDK's
``ReadableSpan`` and handed to that processor (``BatchSpanProcessor`` queues it for its own thread). With no
processor, a finished span is dropped, as the SDK does with an empty processor chain.

Attribute values are taken as given: the callers set only str, bool, int and float values.
"""

from __future__ import annotations

import random
import traceback
from collections.abc import Mapping, Sequence
from time import time_ns
from typing import TYPE_CHECKING, Any

from opentelemetry.trace import (
    NonRecordingSpan,
    Span,
    SpanContext,
    SpanKind,
    Status,
    StatusCode,
    TraceFlags,
    TraceState,
)
from opentelemetry.util import types

if TYPE_CHECKING:
    from opentelemetry.sdk.trace import ReadableSpan, SpanProcessor

_SAMPLED = TraceFlags(TraceFlags.SAMPLED)
_NOT_SAMPLED = TraceFlags(TraceFlags.DEFAULT)
_UNSET = Status(StatusCode.UNSET)
_LOW_64 = (1 << 64) - 1


class RecordedSpan(Span):
    """A sampled span being recorded: its fields, and its recorder to hand it to at the end."""

    __slots__ = (
        "_recorder",
        "name",
        "trace_id",
        "span_id",
        "trace_state",
        "_context",
        "_parent",
        "kind",
        "attributes",
        "events",
        "status",
        "start_time",
        "end_time",
    )

    def __init__(
        self,
        recorder: SpanRecorder,
        name: str,
        trace_id: int,
        span_id: int,
        trace_state: TraceState | None,
        parent: SpanContext | RecordedSpan | None,
        kind: SpanKind,
        attributes: Mapping[str, Any] | None,
    ) -> None:
        self._recorder = recorder
        self.name = name
        # The ids as plain ints: the SpanContext (whose construction validates them) is built only when asked
        # for, which a leaf span (no child, no export) never is.
        self.trace_id = trace_id
        self.span_id = span_id
        self.trace_state = trace_state
        self._context: SpanContext | None = None
        self._parent = parent
        self.kind = kind
        self.attributes: dict[str, Any] = dict(attributes) if attributes else {}
        self.events: list[tuple[str, Mapping[str, Any] | None, int]] | None = None  # made on the first
        self.status = _UNSET
        self.start_time = time_ns()
        self.end_time: int | None = None

    def get_span_context(self) -> SpanContext:
        context = self._context
        if context is None:
            context = self._context = SpanContext(
                self.trace_id, self.span_id, False, _SAMPLED, self.trace_state
            )
        return context

    @property
    def parent(self) -> SpanContext | None:
        """The parent's span context (a local span's, or a caller's), None for a trace's root."""
        parent = self._parent
        return parent.get_span_context() if isinstance(parent, RecordedSpan) else parent

    def set_attributes(self, attributes: Mapping[str, types.AnyValue]) -> None:
        if self.end_time is None:
            self.attributes.update(attributes)

    def set_attribute(self, key: str, value: types.AnyValue) -> None:
        if self.end_time is None:
            self.attributes[key] = value

    def add_event(self, name: str, attributes: types.Attributes = None, timestamp: int | None = None) -> None:
        if self.end_time is not None:
            return
        if self.events is None:
            self.events = []
        self.events.append((name, attributes, timestamp or time_ns()))

    def update_name(self, name: str) -> None:
        if self.end_time is None:
            self.name = name

    def is_recording(self) -> bool:
        return self.end_time is None

    def set_status(self, status: Status | StatusCode, description: str | None = None) -> None:
        if self.end_time is not None:
            return
        self.status = status if isinstance(status, Status) else Status(status, description)

    def record_exception(
        self,
        exception: BaseException,
        attributes: types.Attributes = None,
        timestamp: int | None = None,
        escaped: bool = False,
    ) -> None:
        # The semantic-convention attributes the SDK records for an exception event.
        module, qualname = type(exception).__module__, type(exception).__qualname__
        event: dict[str, Any] = {
            "exception.type": f"{module}.{qualname}" if module and module != "builtins" else qualname,
            "exception.message": str(exception),
            "exception.stacktrace": "".join(
                traceback.format_exception(type(exception), exception, exception.__traceback__)
            ),
            "exception.escaped": str(escaped),
        }
        if attributes:
            event.update(attributes)
        self.add_event("exception", event, timestamp)

    def end(self, end_time: int | None = None) -> None:
        if self.end_time is not None:
            return
        self.end_time = end_time or time_ns()
        self._recorder.finished(self)


class SpanRecorder:
    """Starts spans (sampled: :class:`RecordedSpan`; not: a ``NonRecordingSpan`` that still carries the ids)
    and hands each finished one to ``processor`` as an SDK ``ReadableSpan`` (None: dropped)."""

    __slots__ = ("processor", "_ratio_bound", "_resource", "_scope")

    def __init__(
        self,
        processor: SpanProcessor | None = None,
        *,
        service: str = "guardad",
        sample_ratio: float = 1.0,
        instrumentation: str = "guardad",
    ) -> None:
        self.processor = processor
        # TraceIdRatioBased: a new trace is sampled when the low 64 bits of its id fall under ratio * 2^64.
        self._ratio_bound = _LOW_64 + 1 if sample_ratio >= 1.0 else round(sample_ratio * (_LOW_64 + 1))
        self._resource: Any = None
        self._scope: Any = None
        if processor is not None:  # the SDK is needed only to hand spans on
            from opentelemetry.sdk.resources import Resource
            from opentelemetry.sdk.util.instrumentation import InstrumentationScope

            self._resource = Resource.create({"service.name": service})
            self._scope = InstrumentationScope(instrumentation)

    def start_span(
        self,
        name: str,
        parent: SpanContext | None = None,
        kind: SpanKind = SpanKind.INTERNAL,
        attributes: Mapping[str, Any] | None = None,
    ) -> Span:
        """A child of ``parent`` (a local span's context, or a caller's), or a new trace's root (None)."""
        if parent is not None and parent.is_valid:
            trace_id = parent.trace_id
            sampled = parent.trace_flags.sampled
            trace_state = parent.trace_state
        else:
            trace_id = random.getrandbits(128) or 1
            sampled = (trace_id & _LOW_64) < self._ratio_bound
            trace_state = None
            parent = None
        span_id = random.getrandbits(64) or 1
        if not sampled:
            return NonRecordingSpan(SpanContext(trace_id, span_id, False, _NOT_SAMPLED, trace_state))
        return RecordedSpan(self, name, trace_id, span_id, trace_state, parent, kind, attributes)

    def start_child(
        self,
        name: str,
        parent: RecordedSpan,
        kind: SpanKind = SpanKind.INTERNAL,
        attributes: Mapping[str, Any] | None = None,
    ) -> RecordedSpan:
        """A child of a span this recorder is recording: the same trace, sampled as its parent is (what
        :meth:`start_span` decides from the parent's context, without building it)."""
        return RecordedSpan(
            self,
            name,
            parent.trace_id,
            random.getrandbits(64) or 1,
            parent.trace_state,
            parent,
            kind,
            attributes,
        )

    def finished(self, span: RecordedSpan) -> None:
        processor = self.processor
        if processor is not None:
            processor.on_end(self.readable(span))

    def readable(self, span: RecordedSpan) -> ReadableSpan:
        """``span`` as the SDK's ``ReadableSpan`` (what span processors and exporters take)."""
        from opentelemetry.sdk.trace import Event, ReadableSpan

        events: Sequence[Event] = tuple(Event(n, a, t) for n, a, t in span.events or ())
        return ReadableSpan(
            name=span.name,
            context=span.get_span_context(),
            parent=span.parent,
            resource=self._resource,
            attributes=span.attributes,
            events=events,
            kind=span.kind,
            status=span.status,
            start_time=span.start_time,
            end_time=span.end_time,
            instrumentation_scope=self._scope,
        )

    def shutdown(self) -> None:
        """Flush and stop the processor (the batch exporter's last batch goes out)."""
        if self.processor is not None:
            self.processor.shutdown()
