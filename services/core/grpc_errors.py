"""gRPC plumbing shared by the services: the error interceptor and a server with health and reflection.

:class:`ErrorInterceptor` is the gRPC twin of :func:`services.core.rest.install_error_handlers`: a
:class:`GuardError` becomes the status code of its row of the table (:mod:`services.core.errors`) with its
message and the ``google.rpc.Status`` details of :mod:`services.core.error_details`; anything else is a bug,
logged with its traceback and answered ``INTERNAL`` with a generic message (and ErrorInfo reason INTERNAL).
"""

from __future__ import annotations

import logging
from collections.abc import Awaitable, Callable, Sequence
from typing import TYPE_CHECKING, Any, NoReturn, TypeAlias

import grpc
import grpc.aio
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_health.v1._async import HealthServicer
from grpc_reflection.v1alpha import reflection

from services.core.error_details import INTERNAL_DETAILS as INTERNAL_DETAILS
from services.core.error_details import rpc_status_of
from services.core.error_details import status_code as status_code
from services.core.errors import GuardError

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # the grpc classes are generic only in their stubs
    Handler: TypeAlias = grpc.RpcMethodHandler[Any, Any]
    Context: TypeAlias = grpc.aio.ServicerContext[Any, Any]


async def abort(context: Context, exc: GuardError | None) -> NoReturn:
    """End the call with ``exc``'s status and details (None: an unexpected error, INTERNAL)."""
    status = rpc_status_of(exc)
    await context.abort(status.code, status.details, status.trailing_metadata)
    raise AssertionError("context.abort returned")  # it raises AbortError


class MethodInterceptor(grpc.aio.ServerInterceptor):
    """An interceptor whose wrapper depends on the method only: each method's handler is wrapped once, on
    its first call, instead of on every call. Only methods the server has are kept (a client cannot grow the
    table with made-up names)."""

    def __init__(self) -> None:
        self._wrapped: dict[str, Handler] = {}

    def wrap(self, handler: Handler, method: str) -> Handler:
        """The handler to serve ``method`` (its full name) with."""
        raise NotImplementedError

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler | None:
        method = handler_call_details.method
        wrapped = self._wrapped.get(method)
        if wrapped is not None:
            return wrapped
        handler = await continuation(handler_call_details)
        if handler is None:
            return handler
        wrapped = self._wrapped[method] = self.wrap(handler, method)
        return wrapped


class ErrorInterceptor(MethodInterceptor):
    """Maps exceptions raised by unary-response handlers to gRPC statuses (see the module docstring)."""

    def wrap(self, handler: Handler, method: str) -> Handler:
        return _guard(handler, method)


def _guard(handler: Handler, method: str) -> Handler:
    # Streaming-response handlers (health Watch, reflection) are passed through unchanged.
    if handler.unary_unary is not None:
        return handler._replace(unary_unary=_guarded(handler.unary_unary, method))  # type: ignore[attr-defined,no-any-return]  # a namedtuple
    if handler.stream_unary is not None:
        return handler._replace(stream_unary=_guarded(handler.stream_unary, method))  # type: ignore[attr-defined,no-any-return]  # a namedtuple
    return handler


def _guarded(behavior: Callable[..., Any], method: str) -> Callable[[Any, Context], Awaitable[Any]]:
    async def guarded(request: Any, context: Context) -> Any:
        try:
            return await behavior(request, context)
        except grpc.aio.AbortError:
            raise  # the handler aborted with a status of its own
        except GuardError as exc:
            await abort(context, exc)
        except Exception:
            log.exception("unhandled error in %s", method)
            await abort(context, None)

    return guarded


class ReadinessHealth(HealthServicer):
    """The standard health service, answering SERVING / NOT_SERVING from ``ready()`` at each Check.

    The overall status (service ``""``) and each named service share the one readiness signal. Watchers are
    notified when a Check observes a change.
    """

    def __init__(self, ready: Callable[[], Awaitable[bool]], services: Sequence[str]) -> None:
        super().__init__()
        self._ready = ready
        self._services = ("", *services)

    async def Check(
        self, request: health_pb2.HealthCheckRequest, context: Context
    ) -> health_pb2.HealthCheckResponse:
        try:
            ok = await self._ready()
        except Exception:
            log.exception("readiness check failed")
            ok = False
        status = health_pb2.HealthCheckResponse.SERVING if ok else health_pb2.HealthCheckResponse.NOT_SERVING
        for name in self._services:
            await self.set(name, status)
        return await super().Check(request, context)


_MAX_CONNECTION_AGE_MS = 5 * 60 * 1000


def build_grpc_server(
    address: str,
    register: Callable[[grpc.aio.Server], None],
    services: Sequence[str],
    ready: Callable[[], Awaitable[bool]],
    *,
    max_message_bytes: int = 64 * 1024 * 1024,
    interceptors: Sequence[grpc.aio.ServerInterceptor] = (),
    credentials: grpc.ServerCredentials | None = None,
    service_token: str | None = None,
) -> tuple[grpc.aio.Server, int]:
    """A grpc.aio server (not started) with the error interceptor, health and reflection, bound to
    ``address`` (over TLS with ``credentials``, else plaintext; with ``service_token``, answering only callers
    that send it: :mod:`services.core.service_auth`); returns it with the bound port (useful with port 0). ``register`` adds the servicers,
    ``services`` are their full names (for health and reflection)."""
    # gRPC's 4 MiB default would refuse frames and batches the services' own limits accept; those limits
    # (bytes, pixels, batch size) answer first, with their reasons.
    if service_token is not None:
        from services.core.service_auth import ServiceTokenInterceptor  # it builds on this module

        interceptors = [ServiceTokenInterceptor(service_token), *interceptors]
    from services.core.tracing import TraceInterceptor  # (it builds on MethodInterceptor, above)

    server = grpc.aio.server(
        # Outer ones see the mapped status. The trace's goes after the given ones: as a MethodInterceptor it
        # serves a method's composed handler from its cache, so interceptors before it still see every call.
        interceptors=[*interceptors, TraceInterceptor(), ErrorInterceptor()],
        options=[
            ("grpc.max_receive_message_length", max_message_bytes),
            ("grpc.max_send_message_length", max_message_bytes),
            # Ask clients to reconnect after a while (GOAWAY; calls and streams in flight finish, there is no
            # grace limit), so round_robin clients re-resolve and spread over replicas added since.
            ("grpc.max_connection_age_ms", _MAX_CONNECTION_AGE_MS),
        ],
    )
    register(server)
    health_pb2_grpc.add_HealthServicer_to_server(ReadinessHealth(ready, services), server)
    reflection.enable_server_reflection(
        (*services, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME),
        server,
    )
    port = server.add_secure_port(address, credentials) if credentials else server.add_insecure_port(address)
    return server, port
