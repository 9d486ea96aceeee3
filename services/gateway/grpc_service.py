"""The gateway's gRPC transport (``guardad.v1.Guard``): converts messages, calls the core, converts back.

The tenant comes from the ``authorization: Bearer <key>`` metadata. Unary errors are mapped by the shared
:class:`~services.core.grpc_errors.ErrorInterceptor`; the bidirectional stream maps its own, ending the stream
with the failed step's status.
"""

from __future__ import annotations

import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import TYPE_CHECKING

import grpc.aio
from pydantic import ValidationError

from services.core import tracing
from services.core.errors import GuardError, InvalidInput
from services.core.grpc_errors import MethodInterceptor, abort, build_grpc_server, status_code
from services.core.metrics import grpc_error_reason
from services.core.wire import decision_to_proto, invalid, rules_to_proto, step_from_proto
from services.gateway.core import GatewayCore
from services.gateway.metrics import GatewayMetrics
from services.gateway.schema import CheckInput, CheckOptions, CheckResponse
from services.proto_gen.guardad.v1 import gateway_pb2, gateway_pb2_grpc, types_pb2

SERVICE_NAME = gateway_pb2.DESCRIPTOR.services_by_name["Guard"].full_name
STREAM_SPAN = f"{SERVICE_NAME}/StreamSession"

if TYPE_CHECKING:
    from services.core.grpc_errors import Context, Handler


def _authorization(context: Context) -> str | None:
    for key, value in context.invocation_metadata() or ():
        if key == "authorization":
            return value if isinstance(value, str) else value.decode()
    return None


def input_from_proto(message: gateway_pb2.CheckRequest, *, where: str = "step") -> CheckInput:
    if not message.HasField("step"):
        raise InvalidInput.field(where, "is required")
    step = step_from_proto(message.step, where=where)
    frame: bytes | None = None
    if message.HasField("frame"):
        kind = message.frame.WhichOneof("image")
        frame = getattr(message.frame, kind) if kind else None
    if not message.HasField("options"):
        return CheckInput(step, frame)  # the common case: the shared default options, nothing to validate
    o = message.options
    try:
        options = CheckOptions(
            n=o.n if o.HasField("n") else None,
            k=o.k if o.HasField("k") else None,
            strategy=o.strategy if o.HasField("strategy") else None,
            deadline_ms=o.deadline_ms if o.HasField("deadline_ms") else None,
            model=o.model if o.HasField("model") else None,
            resubmit=o.resubmit,
        )
    except ValidationError as exc:
        fields = invalid(exc, f"{where}.options").fields
        raise InvalidInput(f"{where}.options: {exc}", fields=fields) from exc
    return CheckInput(step, frame, options)


def response_to_proto(response: CheckResponse) -> gateway_pb2.CheckResponse:
    return gateway_pb2.CheckResponse(decision=decision_to_proto(response), trace_id=response.trace_id)


class GuardServicer(gateway_pb2_grpc.GuardServicer):
    def __init__(self, core: GatewayCore) -> None:
        self.core = core

    async def Check(self, request: gateway_pb2.CheckRequest, context: Context) -> gateway_pb2.CheckResponse:
        tenant = self.core.authenticate(_authorization(context))
        return response_to_proto(await self.core.check(tenant, input_from_proto(request)))

    async def CheckBatch(
        self, request: gateway_pb2.CheckBatchRequest, context: Context
    ) -> gateway_pb2.CheckBatchResponse:
        tenant = self.core.authenticate(_authorization(context))
        inputs = [input_from_proto(r, where=f"steps[{i}].step") for i, r in enumerate(request.steps)]
        items = await self.core.check_batch(tenant, inputs, transport="grpc")
        return gateway_pb2.CheckBatchResponse(
            results=[
                gateway_pb2.BatchItem(response=response_to_proto(item.decision))
                if item.decision is not None
                else gateway_pb2.BatchItem(
                    error=item.error or "", status=item.status, detail=item.detail or ""
                )
                for item in items
            ]
        )

    async def ResetSession(
        self, request: gateway_pb2.ResetSessionRequest, context: Context
    ) -> gateway_pb2.ResetSessionResponse:
        tenant = self.core.authenticate(_authorization(context))
        if not request.session_id:
            raise InvalidInput.field("session_id", "is required")
        return gateway_pb2.ResetSessionResponse(reset=await self.core.reset(tenant, request.session_id))

    async def GetRules(self, request: types_pb2.GetRulesRequest, context: Context) -> types_pb2.RuleSetInfo:
        tenant = self.core.authenticate(_authorization(context))
        return rules_to_proto(await self.core.rules(tenant))

    async def StreamSession(
        self, request_iterator: AsyncIterator[gateway_pb2.CheckRequest], context: Context
    ) -> AsyncIterator[gateway_pb2.CheckResponse]:
        """Steps in, decisions out, one for one and in order; the first failed step ends the stream."""
        try:
            tenant = self.core.authenticate(_authorization(context))
            metadata = context.invocation_metadata()
            traceparent = tracing.metadata_value(metadata, tracing.TRACEPARENT)
            tracestate = tracing.metadata_value(metadata, tracing.TRACESTATE)
            async for message in request_iterator:
                started = time.perf_counter()
                # Each step in its own span of the stream's trace (a stream lasts as long as a drive).
                with tracing.incoming(STREAM_SPAN, traceparent, tracestate, **{"rpc.method": STREAM_SPAN}):
                    response = await self.core.check(tenant, input_from_proto(message))
                self.core.metrics.requests.labels("grpc", "StreamSession", "OK").observe(
                    time.perf_counter() - started
                )
                yield response_to_proto(response)
        except GuardError as exc:
            code = status_code(exc).name
            self.core.metrics.requests.labels("grpc", "StreamSession", code).observe(0.0)
            self.core.metrics.errors.labels("grpc", grpc_error_reason(code)).inc()
            await abort(context, exc)


def create_grpc_server(
    core: GatewayCore, address: str, credentials: grpc.ServerCredentials | None = None
) -> tuple[grpc.aio.Server, int]:
    """The Guard gRPC server (with health and reflection) bound to ``address`` (over TLS with
    ``credentials``), not started, and its port."""

    def register(server: grpc.aio.Server) -> None:
        gateway_pb2_grpc.add_GuardServicer_to_server(GuardServicer(core), server)

    return build_grpc_server(
        address,
        register,
        [SERVICE_NAME],
        core.ready,
        interceptors=[RequestMetricsInterceptor(core.metrics)],
        credentials=credentials,
    )


class RequestMetricsInterceptor(MethodInterceptor):
    """Latency of every unary gRPC call by method and final status, and its error (the twin of the REST
    middleware: the same error counts the same).
    Streams count each step inside the servicer, since a stream's lifetime is not a request's latency."""

    def __init__(self, metrics: GatewayMetrics) -> None:
        super().__init__()
        self.metrics = metrics

    def wrap(self, handler: Handler, full_method: str) -> Handler:
        if handler.unary_unary is None:
            return handler
        method = full_method.rsplit("/", 1)[-1]
        inner: Callable[..., Awaitable[object]] = handler.unary_unary  # an aio handler: a coroutine function
        requests, errors = self.metrics.requests, self.metrics.errors

        async def timed(request: object, context: Context) -> object:
            started = time.perf_counter()
            status = "OK"
            try:
                return await inner(request, context)
            except grpc.aio.AbortError:
                code = context.code()
                status = code.name if isinstance(code, grpc.StatusCode) else "ABORTED"
                raise
            except GuardError as exc:
                status = status_code(exc).name
                raise
            except Exception:
                status = "INTERNAL"
                raise
            finally:
                requests.labels("grpc", method, status).observe(time.perf_counter() - started)
                if status != "OK":
                    errors.labels("grpc", grpc_error_reason(status)).inc()

        return handler._replace(unary_unary=timed)  # type: ignore[attr-defined,no-any-return]  # a namedtuple
