"""Server answers -> the error table's classes (:mod:`guardad_client.errors`), for both transports: the one
decoder every client uses (this one, and the servers' clients of each other through ``services.core``).

gRPC: the ``google.rpc.Status`` in the ``grpc-status-details-bin`` trailer, read with protobuf alone through
the wire-compatible mirror messages of ``proto/guardad/client/v1/rpc_status.proto``: the ``ErrorInfo`` reason
picks the class, ``BadRequest`` gives an :class:`InvalidInput` its fields, ``RetryInfo`` a
:class:`RateLimited` its wait. Only a status without details (an old server, a proxy, gRPC's own errors)
falls back to the code. REST: the body's ``error`` (the class name), else the status.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

import grpc
from google.protobuf.any_pb2 import Any as AnyProto
from google.protobuf.message import DecodeError, Message

from guardad_client import errors
from guardad_client._proto.guardad.client.v1 import rpc_status_pb2

M = TypeVar("M", bound=Message)

#: The trailer gRPC servers put a serialized ``google.rpc.Status`` in.
DETAILS_KEY = "grpc-status-details-bin"
# The real messages' names: the mirror types have names of their own, so Any.Unpack cannot be used.
_TYPES: dict[type[Message], str] = {
    rpc_status_pb2.ErrorInfo: "google.rpc.ErrorInfo",
    rpc_status_pb2.BadRequest: "google.rpc.BadRequest",
    rpc_status_pb2.RetryInfo: "google.rpc.RetryInfo",
}


def _failed_call(exc: grpc.RpcError) -> tuple[grpc.StatusCode | None, str, Sequence[tuple[str, Any]]]:
    """(code, details, trailing metadata) of a failed call. The sync ``_InactiveRpcError`` is a grpc.Call
    and grpc.aio's ``AioRpcError`` has the same methods without being one, so both are read by name; a bare
    RpcError (no call) has none of them."""
    code = getattr(exc, "code", None)
    details = getattr(exc, "details", None)
    trailers = getattr(exc, "trailing_metadata", None)
    status_code = code() if callable(code) else None
    return (
        status_code if isinstance(status_code, grpc.StatusCode) else None,
        (details() if callable(details) else None) or "",
        (trailers() if callable(trailers) else None) or (),
    )


def rpc_status(exc: grpc.RpcError) -> rpc_status_pb2.Status | None:
    """The ``google.rpc.Status`` a failed call carries, or None: none sent, one that does not parse, or one
    that does not match the call's code and message (a proxy rewrote the status), as grpcio-status reads it."""
    code, details, trailers = _failed_call(exc)
    for key, value in trailers:
        if key != DETAILS_KEY or not isinstance(value, bytes):
            continue
        try:
            status = rpc_status_pb2.Status.FromString(value)
        except DecodeError:
            return None
        if code is None or status.code != code.value[0] or status.message != details:
            return None
        return status
    return None


def _unpack(details: list[AnyProto], kind: type[M]) -> M | None:
    """The first detail that is a ``kind`` (by the real message's type name), if any."""
    name = _TYPES[kind]
    for detail in details:
        if detail.type_url.rpartition("/")[2] == name:
            try:
                return kind.FromString(detail.value)
            except DecodeError:
                return None
    return None


def from_grpc(exc: grpc.RpcError, message: str | None = None) -> errors.GuardError:
    """A failed call as the table's class: from the ErrorInfo reason, else from the code; ``message``
    defaults to the status's details."""
    code, sent, _ = _failed_call(exc)
    name = code.name if code is not None else "UNKNOWN"
    text = message if message is not None else (sent or name)
    status = rpc_status(exc)
    details = list(status.details) if status is not None else []
    info = _unpack(details, rpc_status_pb2.ErrorInfo)
    bad = _unpack(details, rpc_status_pb2.BadRequest)
    retry = _unpack(details, rpc_status_pb2.RetryInfo)
    cls = errors.by_reason(info.reason) if info is not None and info.domain == errors.DOMAIN else None
    if cls is None:
        cls = errors.by_grpc_code(name)
    error = cls.decoded(text, dict(info.metadata) if info is not None else {})
    if isinstance(error, errors.InvalidInput) and bad is not None:
        error.fields = tuple(errors.FieldViolation(v.field, v.description) for v in bad.field_violations)
    if isinstance(error, errors.RateLimited) and retry is not None and retry.HasField("retry_delay"):
        error.retry_after_s = retry.retry_delay.ToNanoseconds() / 1e9
    return error


def from_failed_call(exc: grpc.RpcError) -> errors.GuardError:
    """:func:`from_grpc` with the message ``CODE: details``, as this client reports a call's failure."""
    code, sent, _ = _failed_call(exc)
    return from_grpc(exc, f"{code.name if code is not None else 'UNKNOWN'}: {sent}")


def from_http(status: int, body: object, headers: Mapping[str, str] | None = None) -> errors.GuardError:
    """An HTTP error answer: the class the body's ``error`` names (when its status agrees), else the status's;
    a ``Retry-After`` (seconds) becomes :attr:`RateLimited.retry_after_s`."""
    name = body.get("error") if isinstance(body, dict) else None
    detail = body.get("detail") if isinstance(body, dict) else body
    cls = errors.by_name(name) if isinstance(name, str) else None
    if cls is None or cls.status_code != status:
        cls = errors.by_http_status(status)
    error = cls.decoded(f"HTTP {status}: {detail}", {})
    if isinstance(error, errors.InvalidInput) and isinstance(detail, list):
        error.fields = tuple(
            errors.FieldViolation(str(f.get("loc", "")), str(f.get("msg", "")))
            for f in detail
            if isinstance(f, dict)
        )
    if isinstance(error, errors.RateLimited) and headers is not None:
        error.retry_after_s = _seconds(headers.get("retry-after"))
    return error


def retry_delay(error: errors.GuardError) -> float | None:
    """How long the server asked to wait before a retry, where it said."""
    return error.retry_after_s if isinstance(error, errors.RateLimited) else None


def _seconds(value: str | None) -> float | None:
    # Retry-After is delay-seconds or an HTTP date; this server sends seconds, a date is read as unknown.
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None
