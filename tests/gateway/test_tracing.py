"""Tracing (services/core/tracing.py): a caller's W3C traceparent becomes the decision's trace_id over REST,
gRPC and the stream, with tracing on or off; the span tree of one revised decision in embedded mode and in
remote mode (logic and revision as real gRPC servers on free ports), its context carried to the model
endpoint; the audit record's trace_id; OTLP export to a collector."""

from __future__ import annotations

import json
import logging
import re
import threading
from collections.abc import Iterator
from concurrent import futures
from typing import Any

import grpc
import grpc.aio
import pytest
from opentelemetry.proto.collector.trace.v1 import trace_service_pb2, trace_service_pb2_grpc
from opentelemetry.sdk.trace import ReadableSpan
from opentelemetry.sdk.trace.export import SimpleSpanProcessor
from opentelemetry.sdk.trace.export.in_memory_span_exporter import InMemorySpanExporter
from opentelemetry.trace import SpanKind

from services.core import tracing
from services.gateway.grpc_service import create_grpc_server as gateway_grpc_server
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc
from services.revision.settings import RevisionSettings
from tests.faults.conftest import KEY, gateway, step
from tests.gateway.conftest import SAFE
from tests.revision.fake_openai import FakeOpenAI

TRACE_ID = "4bf92f3577b34da6a3ce929d0e0e4736"
CALLER_SPAN = "00f067aa0ba902b7"
TRACEPARENT = f"00-{TRACE_ID}-{CALLER_SPAN}-01"


@pytest.fixture(params=["tracing off", "tracing on"])
def maybe_spans(request: pytest.FixtureRequest) -> Iterator[None]:
    if request.param == "tracing off":
        yield
        return
    tracing.enable()  # recorded, handed to no processor (export off)
    try:
        yield
    finally:
        tracing.shutdown()


def tree(finished: tuple[ReadableSpan, ...]) -> list[Any]:
    """The spans as a nested list of names, children in start order: [name, [children...]] per root."""
    by_parent: dict[int | None, list[ReadableSpan]] = {}
    ids = {s.context.span_id for s in finished}
    for s in finished:
        parent = s.parent.span_id if s.parent is not None and s.parent.span_id in ids else None
        by_parent.setdefault(parent, []).append(s)

    def build(parent: int | None) -> list[Any]:
        children = sorted(by_parent.get(parent, []), key=lambda s: s.start_time or 0)
        return [[s.name, build(s.context.span_id)] for s in children]

    return build(None)


def by_name(finished: tuple[ReadableSpan, ...], name: str) -> ReadableSpan:
    (found,) = [s for s in finished if s.name == name]
    return found


def _violating(seq: int = 1) -> dict[str, Any]:
    return step("car", seq, red=True) | {"options": {"strategy": "reprompt", "deadline_ms": 2000}}


def _check_model_call(finished: tuple[ReadableSpan, ...], fake_openai: FakeOpenAI, sid: str) -> None:
    """The model endpoint got the model call span's context (its own spans would join the trace)."""
    call = by_name(finished, "model.call")
    assert call.kind is SpanKind.CLIENT
    (headers,) = fake_openai.headers(sid)
    assert headers["traceparent"] == f"00-{TRACE_ID}-{call.context.span_id:016x}-01"


# --- embedded ------------------------------------------------------------------------------------------------
async def test_span_tree_of_one_revised_decision_embedded(
    spans: InMemorySpanExporter, fake_openai: FakeOpenAI, caplog: pytest.LogCaptureFixture
) -> None:
    sid = "embedded"
    revision = RevisionSettings(model_url=fake_openai.base_url(f"act{SAFE}", sid), request_timeout_s=2.0)
    async with gateway(revision=revision) as (client, _core):
        with caplog.at_level(logging.INFO, logger="guardad.audit"):
            r = await client.post("/v1/guard/check", json=_violating(), headers={"traceparent": TRACEPARENT})
    assert r.status_code == 200, r.text
    decision = r.json()
    assert decision["revised"] and decision["strategy"] == "reprompt"
    assert decision["trace_id"] == TRACE_ID
    (audit,) = [json.loads(rec.getMessage()) for rec in caplog.records if rec.name == "guardad.audit"]
    assert audit["trace_id"] == TRACE_ID

    finished = spans.get_finished_spans()
    assert tree(finished) == [
        [
            "POST /v1/guard/check",
            [
                ["logic", [["store.read", []], ["store.append", []]]],
                ["revision", [["model.call", []]]],
                ["commit", [["store.replace", []]]],
            ],
        ]
    ]
    assert {format(s.context.trace_id, "032x") for s in finished} == {TRACE_ID}
    root = by_name(finished, "POST /v1/guard/check")
    assert root.kind is SpanKind.SERVER
    assert root.parent is not None and root.parent.is_remote and root.parent.span_id == int(CALLER_SPAN, 16)
    assert root.attributes is not None and root.attributes["http.response.status_code"] == 200
    # The request's span is the decision's: its outline is on it.
    assert root.attributes["guardad.revised"] is True and root.attributes["guardad.session_id"] == "car"
    assert root.attributes["guardad.strategy"] == "reprompt" and root.attributes["guardad.seq"] == 1
    _check_model_call(finished, fake_openai, sid)


# --- remote --------------------------------------------------------------------------------------------------
async def test_span_tree_of_one_revised_decision_remote(
    spans: InMemorySpanExporter, fake_openai: FakeOpenAI, remote_parts: tuple[str, str]
) -> None:
    logic_target, revision_target = remote_parts
    async with gateway(logic_target=logic_target, revision_target=revision_target) as (client, _core):
        r = await client.post("/v1/guard/check", json=_violating(), headers={"traceparent": TRACEPARENT})
    assert r.status_code == 200, r.text
    assert r.json()["revised"] and r.json()["trace_id"] == TRACE_ID

    finished = spans.get_finished_spans()
    assert tree(finished) == [
        [
            "POST /v1/guard/check",
            [
                ["logic", [["guardad.v1.Logic/Update", [["store.read", []], ["store.append", []]]]]],
                ["revision", [["guardad.v1.Revision/Revise", [["model.call", []]]]]],
                ["commit", [["guardad.v1.Logic/Commit", [["store.replace", []]]]]],
            ],
        ]
    ]
    assert {format(s.context.trace_id, "032x") for s in finished} == {TRACE_ID}
    for name in ("guardad.v1.Logic/Update", "guardad.v1.Revision/Revise", "guardad.v1.Logic/Commit"):
        served = by_name(finished, name)
        assert served.kind is SpanKind.SERVER
        assert served.parent is not None and served.parent.is_remote  # continued from the gRPC metadata
    _check_model_call(finished, fake_openai, "remote")


async def test_a_batch_gives_each_step_a_decision_span(spans: InMemorySpanExporter) -> None:
    async with gateway() as (client, _core):
        r = await client.post(
            "/v1/guard/check:batch",
            json={"steps": [step("car", 1), step("car", 2, red=True)]},
            headers={"traceparent": TRACEPARENT},
        )
    assert r.status_code == 200, r.text
    assert [item["decision"]["trace_id"] for item in r.json()["results"]] == [TRACE_ID, TRACE_ID]
    finished = spans.get_finished_spans()
    decision = [["logic", [["store.read", []], ["store.append", []]]]]
    # The second step's window is the one the first wrote (the window cache): no read; its revision (the safe
    # fallback, no model) answers what the logic stored, so nothing is committed.
    second = [["logic", [["store.append", []]]], ["revision", []]]
    assert tree(finished) == [["POST /v1/guard/check:batch", [["decision", decision], ["decision", second]]]]
    outlines = [s.attributes for s in finished if s.name == "decision"]
    assert [(a or {}).get("guardad.violation") for a in outlines] == [False, True]


# --- the caller's trace id is the decision's ---------------------------------------------------------------
@pytest.mark.usefixtures("maybe_spans")
async def test_rest_traceparent_is_the_trace_id() -> None:
    async with gateway() as (client, _core):
        r = await client.post("/v1/guard/check", json=step("car", 1), headers={"traceparent": TRACEPARENT})
        assert r.status_code == 200, r.text
        assert r.json()["trace_id"] == TRACE_ID
        # Without one: a fresh id of the same form for each decision.
        ids = [
            (await client.post("/v1/guard/check", json=step("car", seq))).json()["trace_id"] for seq in (2, 3)
        ]
        # A malformed traceparent is ignored (W3C: start a new trace).
        bad = await client.post("/v1/guard/check", json=step("car", 4), headers={"traceparent": "00-zz-01"})
    assert all(re.fullmatch(r"[0-9a-f]{32}", i) for i in ids) and len(set(ids)) == 2
    assert TRACE_ID not in ids
    assert bad.status_code == 200 and bad.json()["trace_id"] not in (TRACE_ID, *ids)


@pytest.mark.usefixtures("maybe_spans")
async def test_grpc_traceparent_is_the_trace_id() -> None:
    async with gateway() as (_client, core):
        server, port = gateway_grpc_server(core, "127.0.0.1:0")
        await server.start()
        try:
            async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
                stub = gateway_pb2_grpc.GuardStub(channel)
                metadata = (("authorization", f"Bearer {KEY}"), ("traceparent", TRACEPARENT))

                def request(seq: int) -> gateway_pb2.CheckRequest:
                    message = gateway_pb2.CheckRequest()
                    message.step.session_id, message.step.seq = "car", seq
                    message.step.timestamp = seq * 0.1
                    message.step.action.text = "keep going straight"
                    return message

                unary = await stub.Check(request(1), metadata=metadata)
                streamed = [
                    r async for r in stub.StreamSession(iter([request(2), request(3)]), metadata=metadata)
                ]
                plain = await stub.Check(request(4), metadata=metadata[:1])
        finally:
            await server.stop(0)
    assert unary.trace_id == TRACE_ID
    assert [r.trace_id for r in streamed] == [TRACE_ID, TRACE_ID]
    assert re.fullmatch(r"[0-9a-f]{32}", plain.trace_id) and plain.trace_id != TRACE_ID


async def test_with_tracing_on_a_decision_without_traceparent_is_its_own_trace(
    spans: InMemorySpanExporter,
) -> None:
    async with gateway() as (client, _core):
        r = await client.post("/v1/guard/check", json=step("car", 1))
    root = by_name(spans.get_finished_spans(), "POST /v1/guard/check")
    assert root.parent is None
    assert r.json()["trace_id"] == format(root.context.trace_id, "032x")


async def test_tracing_off_makes_no_spans(fake_openai: FakeOpenAI) -> None:
    exporter = InMemorySpanExporter()
    processor = SimpleSpanProcessor(exporter)  # made but never given to tracing
    revision = RevisionSettings(model_url=fake_openai.base_url(f"act{SAFE}", "off"), request_timeout_s=2.0)
    async with gateway(revision=revision) as (client, _core):
        r = await client.post("/v1/guard/check", json=_violating(), headers={"traceparent": TRACEPARENT})
    assert r.json()["revised"] and r.json()["trace_id"] == TRACE_ID
    assert not tracing.enabled() and exporter.get_finished_spans() == ()
    # Off, the caller's context still goes on to the model endpoint, unchanged.
    (headers,) = fake_openai.headers("off")
    assert headers["traceparent"] == TRACEPARENT
    processor.shutdown()


# --- settings and export -------------------------------------------------------------------------------------
def test_settings_default_off_and_read_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    assert not tracing.TracingSettings().enabled
    assert tracing.TracingSettings().otlp_endpoint is None
    monkeypatch.setenv("GUARDAD_TRACING_ENABLED", "true")
    monkeypatch.setenv("GUARDAD_TRACING_OTLP_ENDPOINT", "http://collector:4317")
    settings = tracing.TracingSettings()
    assert settings.enabled and settings.otlp_endpoint == "http://collector:4317"
    tracing.configure(tracing.TracingSettings(enabled=False))
    assert not tracing.enabled()


class _Collector(trace_service_pb2_grpc.TraceServiceServicer):
    """An OTLP/gRPC trace collector that keeps what it is sent."""

    def __init__(self) -> None:
        self.requests: list[trace_service_pb2.ExportTraceServiceRequest] = []
        self.lock = threading.Lock()

    def Export(
        self, request: trace_service_pb2.ExportTraceServiceRequest, context: grpc.ServicerContext
    ) -> trace_service_pb2.ExportTraceServiceResponse:
        with self.lock:
            self.requests.append(request)
        return trace_service_pb2.ExportTraceServiceResponse()


def test_otlp_export_reaches_a_collector() -> None:
    collector = _Collector()
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=2))
    trace_service_pb2_grpc.add_TraceServiceServicer_to_server(collector, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        tracing.configure(
            tracing.TracingSettings(enabled=True, otlp_endpoint=f"http://127.0.0.1:{port}"), service="logic"
        )
        assert tracing.enabled()
        with tracing.span("decision"):
            exported_id = tracing.trace_id()
        tracing.shutdown()  # flushes the batch
        assert not tracing.enabled()
    finally:
        server.stop(0)
    sent = [
        (resource.resource, s)
        for request in collector.requests
        for resource in request.resource_spans
        for scope in resource.scope_spans
        for s in scope.spans
    ]
    ((resource, exported),) = sent
    assert exported.name == "decision" and exported.trace_id.hex() == exported_id
    names = {a.key: a.value.string_value for a in resource.attributes}
    assert names["service.name"] == "guardad-logic"
