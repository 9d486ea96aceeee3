"""The gRPC form of the error table (:mod:`services.core.errors`): a ``google.rpc.Status`` with details.

Every error a server sends carries, in the standard ``grpc-status-details-bin`` trailer:

- ``google.rpc.ErrorInfo``: ``reason`` the class's reason (``TOO_LARGE``, ``RATE_LIMITED``, ...), ``domain``
  ``guardad``, ``metadata`` ``{"error": <class name>}`` plus the class's own (a rule error's source, line, col);
- ``google.rpc.BadRequest`` with one field violation per field an :class:`InvalidInput` names;
- ``google.rpc.RetryInfo`` (``retry_delay``) on a :class:`RateLimited` whose wait is known.

:func:`error_from_rpc` is the one decoder every client uses (:func:`guardad_client.decode.from_grpc`, the
Python client's, which reads these details with protobuf alone): the ErrorInfo reason picks the class; only a
status without details (an old server, a proxy, gRPC's own errors) falls back to the code.
"""

from __future__ import annotations

from typing import Any, NamedTuple, cast

import grpc
from google.protobuf.any_pb2 import Any as AnyProto
from google.protobuf.message import DecodeError
from google.rpc import error_details_pb2, status_pb2
from grpc_status import rpc_status

from guardad_client.decode import from_grpc as error_from_rpc
from services.core.errors import DOMAIN, GuardError, InvalidInput, RateLimited

__all__ = ["INTERNAL_DETAILS", "RpcStatus", "error_from_rpc", "rich_status", "rpc_status_of", "status_code"]

#: The message of an unexpected error (a bug); its traceback stays in the server's log.
INTERNAL_DETAILS = "internal error"

_CODES: dict[str, grpc.StatusCode] = {code.name: code for code in grpc.StatusCode}


class RpcStatus(NamedTuple):
    """What a server aborts with: ``context.abort(code, details, trailing_metadata)``."""

    code: grpc.StatusCode
    details: str
    trailing_metadata: tuple[tuple[str, str | bytes], ...]


def status_code(exc: GuardError) -> grpc.StatusCode:
    """The gRPC code of an error's class (a name that is not a gRPC code would be INTERNAL)."""
    return _CODES.get(exc.grpc_code, grpc.StatusCode.INTERNAL)


def _pack(message: Any) -> AnyProto:
    packed = AnyProto()
    packed.Pack(message)
    return packed


def rpc_status_of(exc: GuardError | None) -> RpcStatus:
    """The status for ``exc``, with its details; None is an unexpected error (INTERNAL, no message)."""
    error = exc if exc is not None else GuardError(INTERNAL_DETAILS)
    code = status_code(error)
    info = error_details_pb2.ErrorInfo(
        reason=type(error).reason,
        domain=DOMAIN,
        metadata={"error": type(error).__name__, **error.error_metadata()},
    )
    details = [_pack(info)]
    if isinstance(error, InvalidInput) and error.fields:
        bad = error_details_pb2.BadRequest(
            field_violations=[
                error_details_pb2.BadRequest.FieldViolation(field=v.field, description=v.description)
                for v in error.fields
            ]
        )
        details.append(_pack(bad))
    if isinstance(error, RateLimited) and error.retry_after_s is not None:
        retry = error_details_pb2.RetryInfo()
        retry.retry_delay.FromNanoseconds(max(0, round(error.retry_after_s * 1e9)))
        details.append(_pack(retry))
    status = rpc_status.to_status(
        status_pb2.Status(code=code.value[0], message=error.message, details=details)
    )
    return RpcStatus(status.code, status.details, tuple(status.trailing_metadata))


def rich_status(exc: grpc.RpcError) -> status_pb2.Status | None:
    """The ``google.rpc.Status`` a failed call carries, as googleapis' own message (for tests and tools that
    look at what a server sent), or None (none sent, or one that does not match the call's code and message:
    a proxy rewrote the status). Clients decode with :func:`error_from_rpc` instead."""
    try:
        # A failed call is a grpc.Call too (the sync _InactiveRpcError and grpc.aio's AioRpcError alike).
        status: status_pb2.Status | None = rpc_status.from_call(cast(grpc.Call, exc))
    except (ValueError, DecodeError):
        return None
    return status
