"""Server answers -> the shared error taxonomy, for both transports."""

from __future__ import annotations

from services.core import errors

_BY_STATUS: dict[int, type[errors.GuardError]] = {
    400: errors.InvalidInput,
    401: errors.Unauthenticated,
    403: errors.Forbidden,
    404: errors.NotFound,
    409: errors.Conflict,
    413: errors.TooLarge,
    429: errors.RateLimited,
    503: errors.NotReady,
    504: errors.DeadlineExceeded,
}
_BY_GRPC: dict[str, type[errors.GuardError]] = {
    "INVALID_ARGUMENT": errors.InvalidInput,
    "UNAUTHENTICATED": errors.Unauthenticated,
    "PERMISSION_DENIED": errors.Forbidden,
    "NOT_FOUND": errors.NotFound,
    "FAILED_PRECONDITION": errors.Conflict,
    "ALREADY_EXISTS": errors.Conflict,
    "RESOURCE_EXHAUSTED": errors.RateLimited,
    "UNAVAILABLE": errors.NotReady,
    "DEADLINE_EXCEEDED": errors.DeadlineExceeded,
}

RETRYABLE_STATUS = frozenset({429, 503})
RETRYABLE_GRPC = frozenset({"UNAVAILABLE", "RESOURCE_EXHAUSTED"})


def from_http(status: int, detail: object) -> errors.GuardError:
    cls = _BY_STATUS.get(status, errors.GuardError)
    return cls(f"HTTP {status}: {detail}")


def from_grpc(code: str, detail: str) -> errors.GuardError:
    cls = _BY_GRPC.get(code, errors.GuardError)
    return cls(f"{code}: {detail}")
