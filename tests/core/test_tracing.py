"""The trace context of services/core/tracing.py on its own: what a caller's traceparent and tracestate become,
what goes on to the next hop, and the parent links of nested spans (the decision's span tree is checked
end to end in tests/gateway/test_tracing.py)."""

from __future__ import annotations

import pytest
from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter

from services.core import tracing

TRACE_ID = "4bf92f3577b34da6a3ce929d0e0e4736"
TRACEPARENT = f"00-{TRACE_ID}-00f067aa0ba902b7-01"
TRACESTATE = "vendor=x1,other=y2"


def test_tracing_off_passes_the_callers_context_on_unchanged() -> None:
    assert tracing.trace_id() is None and tracing.inject() == {} and tracing.grpc_metadata() is None
    with tracing.incoming("req", TRACEPARENT, TRACESTATE) as s:
        assert s is None
        assert tracing.trace_id() == TRACE_ID
        assert tracing.inject() == {"traceparent": TRACEPARENT, "tracestate": TRACESTATE}
        assert dict(tracing.grpc_metadata() or ()) == {"traceparent": TRACEPARENT, "tracestate": TRACESTATE}
        with tracing.span("stage") as inner:
            assert inner is None
    assert tracing.trace_id() is None  # restored after the request


def test_tracing_on_continues_the_trace_with_its_own_span_ids(spans: InMemorySpanExporter) -> None:
    with tracing.incoming("req", TRACEPARENT, TRACESTATE) as server:
        assert server is not None
        with tracing.span("logic") as logic:
            assert logic is not None
            with tracing.span("store.append"):
                carried = tracing.inject()
        assert tracing.current() is server
    by_name = {s.name: s for s in spans.get_finished_spans()}
    req, stage, store = by_name["req"], by_name["logic"], by_name["store.append"]
    assert (
        req.parent is not None and req.parent.is_remote and f"{req.parent.span_id:016x}" == "00f067aa0ba902b7"
    )
    assert stage.parent == req.context and store.parent == stage.context
    assert {f"{s.context.trace_id:032x}" for s in by_name.values()} == {TRACE_ID}
    assert carried == {
        "traceparent": f"00-{TRACE_ID}-{store.context.span_id:016x}-01",
        "tracestate": TRACESTATE,
    }


def test_an_unsampled_callers_trace_is_followed_and_not_recorded(spans: InMemorySpanExporter) -> None:
    unsampled = f"00-{TRACE_ID}-00f067aa0ba902b7-00"
    with tracing.incoming("req", unsampled) as s:
        assert s is not None and not s.is_recording()
        assert tracing.trace_id() == TRACE_ID
        assert tracing.inject()["traceparent"].endswith("-00")
    assert spans.get_finished_spans() == ()


@pytest.mark.parametrize("bad", ["00-zz-01", f"00-{'0' * 32}-00f067aa0ba902b7-01", "garbage"])
def test_a_malformed_traceparent_starts_a_new_trace(bad: str, spans: InMemorySpanExporter) -> None:
    with tracing.incoming("req", bad):
        new = tracing.trace_id()
    assert new is not None and new != TRACE_ID
    (req,) = spans.get_finished_spans()
    assert req.parent is None


def test_an_exception_marks_the_span_failed(spans: InMemorySpanExporter) -> None:
    with pytest.raises(RuntimeError), tracing.span("stage"):
        raise RuntimeError("store down")
    (stage,) = spans.get_finished_spans()
    assert not stage.status.is_ok and stage.status.description == "RuntimeError: store down"
    assert [e.name for e in stage.events] == ["exception"]
