"""The error taxonomy. Every error the services raise on purpose derives from :class:`GuardError`.

- :class:`InvalidInput` (400 / INVALID_ARGUMENT): the request is malformed or breaks a rule of the API.
- :class:`RuleError` (400 / INVALID_ARGUMENT): a rule file does not parse or does not validate.
- :class:`NotFound` (404 / NOT_FOUND): a session or resource does not exist.
- :class:`Conflict` (409 / ALREADY_EXISTS or FAILED_PRECONDITION): a stale or reused sequence number.
- :class:`TooLarge` (413 / RESOURCE_EXHAUSTED): a body, frame or list is over its configured limit.
- :class:`Unauthenticated` (401) and :class:`Forbidden` (403).
- :class:`RateLimited` (429 / RESOURCE_EXHAUSTED).
- :class:`NotReady` (503 / UNAVAILABLE): a dependency (Redis, a model, a remote service) cannot serve now.
- :class:`DeadlineExceeded` (504 / DEADLINE_EXCEEDED).

Transports map these with one table each (HTTP status here, gRPC code name beside it); anything else is a bug
and becomes 500 / INTERNAL.
"""

from __future__ import annotations


class GuardError(Exception):
    """Base class: carries the HTTP status and the gRPC status code name for its transport mappings."""

    status_code: int = 500
    grpc_code: str = "INTERNAL"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class InvalidInput(GuardError):
    status_code = 400
    grpc_code = "INVALID_ARGUMENT"


class RuleError(InvalidInput):
    """A rule file problem, reported as ``file:line:col: message``."""

    def __init__(self, message: str, *, source: str = "<rules>", line: int = 0, col: int = 0) -> None:
        self.source, self.line, self.col, self.detail = source, line, col, message
        super().__init__(f"{source}:{line}:{col}: {message}")


class NotFound(GuardError):
    status_code = 404
    grpc_code = "NOT_FOUND"


class Conflict(GuardError):
    status_code = 409
    grpc_code = "FAILED_PRECONDITION"


class TooLarge(GuardError):
    status_code = 413
    grpc_code = "RESOURCE_EXHAUSTED"


class Unauthenticated(GuardError):
    status_code = 401
    grpc_code = "UNAUTHENTICATED"


class Forbidden(GuardError):
    status_code = 403
    grpc_code = "PERMISSION_DENIED"


class RateLimited(GuardError):
    status_code = 429
    grpc_code = "RESOURCE_EXHAUSTED"


class NotReady(GuardError):
    status_code = 503
    grpc_code = "UNAVAILABLE"


class DeadlineExceeded(GuardError):
    status_code = 504
    grpc_code = "DEADLINE_EXCEEDED"
