"""The lean span recorder (services/core/span_recorder.py) against the OpenTelemetry SDK it stands in for:
the same sampling decisions, ids, parent links, trace state, attributes, status and exception events, handed
to an SDK span processor as ReadableSpans; nothing handed on without a processor."""

from __future__ import annotations

import pytest
from opentelemetry import trace
from opentelemetry.sdk.trace import TracerProvider
from opentelemetry.sdk.trace.export import SimpleSpanProcessor
from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter
from opentelemetry.sdk.trace.sampling import Decision, TraceIdRatioBased
from opentelemetry.trace import (
    NonRecordingSpan,
    SpanContext,
    SpanKind,
    StatusCode,
    TraceFlags,
    TraceState,
)

from services.core.span_recorder import RecordedSpan, SpanRecorder


def _remote_parent(sampled: bool, state: TraceState | None = None) -> SpanContext:
    flags = TraceFlags(TraceFlags.SAMPLED if sampled else TraceFlags.DEFAULT)
    return SpanContext(0x4BF92F3577B34DA6A3CE929D0E0E4736, 0x00F067AA0BA902B7, True, flags, state)


def test_new_traces_are_sampled_as_the_sdks_trace_id_ratio_sampler_decides() -> None:
    for ratio in (0.0, 0.25, 0.5, 0.9, 1.0):
        recorder = SpanRecorder(sample_ratio=ratio)
        sdk = TraceIdRatioBased(ratio)
        sampled = 0
        for _ in range(400):
            span = recorder.start_span("root")
            ctx = span.get_span_context()
            expected = sdk.should_sample(None, ctx.trace_id, "root").decision is Decision.RECORD_AND_SAMPLE
            assert isinstance(span, RecordedSpan) is expected
            assert ctx.trace_flags.sampled is expected and ctx.is_valid
            sampled += expected
        if 0.0 < ratio < 1.0:
            assert 0.5 * ratio * 400 < sampled < 1.5 * ratio * 400


@pytest.mark.parametrize("parent_sampled", [True, False])
def test_a_parents_sampled_flag_is_followed_whatever_the_ratio(parent_sampled: bool) -> None:
    state = TraceState([("vendor", "x1")])
    for ratio in (0.0, 1.0):
        child = SpanRecorder(sample_ratio=ratio).start_span("child", _remote_parent(parent_sampled, state))
        ctx = child.get_span_context()
        assert ctx.trace_id == 0x4BF92F3577B34DA6A3CE929D0E0E4736
        assert ctx.span_id not in (0, 0x00F067AA0BA902B7) and not ctx.is_remote
        assert ctx.trace_flags.sampled is parent_sampled
        assert ctx.trace_state == state  # carried on, as the SDK does
        assert isinstance(child, RecordedSpan) is parent_sampled


def test_a_child_of_a_local_span_is_in_its_trace() -> None:
    recorder = SpanRecorder()
    root = recorder.start_span("root")
    child = recorder.start_span("child", root.get_span_context())
    assert isinstance(root, RecordedSpan) and root.parent is None
    assert isinstance(child, RecordedSpan) and child.parent == root.get_span_context()
    assert child.get_span_context().trace_id == root.get_span_context().trace_id


def _same_operations(span: trace.Span) -> None:
    span.set_attribute("guardad.seq", 3)
    span.set_attributes({"guardad.revised": True, "guardad.strategy": "reprompt"})
    span.update_name("POST /v1/guard/check")
    span.add_event("note", {"k": 1})
    try:
        raise ValueError("bad step")
    except ValueError as exc:
        span.record_exception(exc)
        span.set_status(trace.Status(StatusCode.ERROR, "ValueError: bad step"))
    span.end()
    span.set_attribute("after.end", 1)  # ignored: the span has ended
    span.end()  # a second end hands nothing on


def test_a_finished_span_reaches_the_processor_as_the_sdk_would_hand_it() -> None:
    ours, theirs = InMemorySpanExporter(), InMemorySpanExporter()
    recorder = SpanRecorder(SimpleSpanProcessor(ours), service="guardad-logic")
    provider = TracerProvider()
    provider.add_span_processor(SimpleSpanProcessor(theirs))
    parent = _remote_parent(True)
    _same_operations(recorder.start_span("x", parent, SpanKind.SERVER, {"rpc.method": "m"}))
    sdk_parent = trace.set_span_in_context(NonRecordingSpan(parent))
    _same_operations(
        provider.get_tracer("guardad").start_span("x", sdk_parent, SpanKind.SERVER, {"rpc.method": "m"})
    )
    (a,), (b,) = ours.get_finished_spans(), theirs.get_finished_spans()
    assert a.name == b.name == "POST /v1/guard/check"
    assert a.kind is b.kind is SpanKind.SERVER
    assert a.parent == b.parent and a.parent is not None and a.parent.is_remote
    assert a.context.trace_id == b.context.trace_id and a.context.trace_flags == b.context.trace_flags
    assert dict(a.attributes or {}) == dict(b.attributes or {})
    assert a.status.status_code is b.status.status_code is StatusCode.ERROR
    assert a.status.description == b.status.description
    assert [e.name for e in a.events] == [e.name for e in b.events] == ["note", "exception"]
    for ea, eb in zip(a.events, b.events, strict=True):
        assert set(ea.attributes or {}) == set(eb.attributes or {})
        for key in ("k", "exception.type", "exception.message", "exception.escaped"):
            assert (ea.attributes or {}).get(key) == (eb.attributes or {}).get(key)
    assert a.start_time is not None and a.end_time is not None and a.start_time <= a.end_time
    assert a.resource.attributes["service.name"] == "guardad-logic"
    assert a.instrumentation_scope is not None and a.instrumentation_scope.name == "guardad"
    provider.shutdown()


def test_without_a_processor_a_finished_span_goes_nowhere() -> None:
    recorder = SpanRecorder()
    span = recorder.start_span("x")
    assert isinstance(span, RecordedSpan) and span.is_recording()
    span.end()
    assert not span.is_recording() and span.end_time is not None
