"""Server answers -> the shared error taxonomy, for both transports, read from the one table
(:mod:`services.core.errors`; gRPC details decoded by :mod:`services.core.error_details`)."""

from __future__ import annotations

from collections.abc import Mapping

import grpc

from services.core import errors
from services.core.error_details import error_from_rpc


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


def from_grpc(exc: grpc.RpcError) -> errors.GuardError:
    """A failed call: the class its ``ErrorInfo`` reason names, else its code's."""
    code = exc.code()
    name = code.name if isinstance(code, grpc.StatusCode) else "UNKNOWN"
    return error_from_rpc(exc, f"{name}: {exc.details() or ''}")


def retry_delay(error: errors.GuardError) -> float | None:
    """How long the server asked to wait before a retry, where it said."""
    return error.retry_after_s if isinstance(error, errors.RateLimited) else None


def _seconds(value: str | None) -> float | None:
    # Retry-After is delay-seconds or an HTTP date; this server sends seconds, a date is read as unknown.
    try:
        return float(value) if value is not None else None
    except ValueError:
        return None
