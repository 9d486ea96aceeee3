"""The error taxonomy and its one table. Every error the GuardAD servers raise on purpose derives from
:class:`GuardError`; each class carries its row of the table as class attributes, and every transport and
every client reads them from here: the servers' REST handler and gRPC interceptor (through
``services.core.errors``, which re-exports this module), the service-to-service clients and this client. It
lives in the client's distribution because the vehicle side needs it without the servers; it imports nothing
but the standard library.

================  ====  ===================  =================  =========  ===================================
class             HTTP  gRPC code            reason             retryable  what
================  ====  ===================  =================  =========  ===================================
InvalidInput      400   INVALID_ARGUMENT     INVALID_INPUT      no         malformed, or breaks an API rule
RuleError         400   INVALID_ARGUMENT     RULE_ERROR         no         a rule file does not parse/validate
Unauthenticated   401   UNAUTHENTICATED      UNAUTHENTICATED    no         missing or malformed API key
Forbidden         403   PERMISSION_DENIED    FORBIDDEN          no         unknown API key
NotFound          404   NOT_FOUND            NOT_FOUND          no         no such session or resource
Conflict          409   FAILED_PRECONDITION  CONFLICT           no         a stale or reused seq
TooLarge          413   OUT_OF_RANGE         TOO_LARGE          no         body/frame/entities/batch too big
RateLimited       429   RESOURCE_EXHAUSTED   RATE_LIMITED       yes        tenant over its rate
GuardError        500   INTERNAL             INTERNAL           no         a bug (any other exception)
NotReady          503   UNAVAILABLE          NOT_READY          yes        Redis/model/remote service down
DeadlineExceeded  504   DEADLINE_EXCEEDED    DEADLINE_EXCEEDED  no         the request's deadline passed
================  ====  ===================  =================  =========  ===================================

``reason`` is the class name in UPPER_SNAKE_CASE (the base class, which stands for a bug, is INTERNAL), sent
over gRPC as the ``google.rpc.ErrorInfo`` reason (domain :data:`DOMAIN`); the REST body's ``error`` field is
the class name itself. Clients decode the reason first (:func:`by_reason`) and fall back to the code
(:func:`by_grpc_code`, :func:`by_http_status`) only when a status has no details (an old server, a proxy, or
gRPC's own errors).

Every gRPC code is one class's except INVALID_ARGUMENT, which :class:`RuleError` shares with its base class
:class:`InvalidInput` (a rule error *is* invalid input; the reason tells them apart, and without details it
decodes as InvalidInput). TooLarge is OUT_OF_RANGE, not RESOURCE_EXHAUSTED: an oversized request is a value
outside its configured range that will never succeed as sent, while RESOURCE_EXHAUSTED is what gRPC clients
treat as "back off and retry" (a quota). The limits are a property of the request, not of the server's state,
so neither RESOURCE_EXHAUSTED nor UNAVAILABLE fits; OUT_OF_RANGE keeps a code of its own, apart from the
INVALID_ARGUMENT of malformed input, so even a client that reads only codes tells the two apart.

``retryable``: the same request may succeed later (honouring :attr:`RateLimited.retry_after_s` when known).
Nothing else is retried by any client; in particular a too-large request is sent once.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass

#: The ``google.rpc.ErrorInfo`` domain of every error the services send.
DOMAIN = "guardad"


@dataclass(frozen=True)
class FieldViolation:
    """One field of a request that is wrong: its path (``step.entities[2].class``) and what is wrong with it;
    sent over gRPC as a ``google.rpc.BadRequest.FieldViolation``."""

    field: str
    description: str


class GuardError(Exception):
    """Base class: carries the error's row of the table (HTTP status, gRPC status code name, reason,
    retryable) for its transport mappings."""

    status_code: int = 500
    grpc_code: str = "INTERNAL"
    reason: str = "INTERNAL"
    retryable: bool = False

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message

    def error_metadata(self) -> dict[str, str]:
        """Extra ``ErrorInfo`` metadata this error sends (besides ``error``, its class name)."""
        return {}

    @classmethod
    def decoded(cls, message: str, metadata: Mapping[str, str]) -> GuardError:
        """The error as a client rebuilds it from the wire: ``message`` as sent, and the ``ErrorInfo``
        metadata (subclasses with their own constructor arguments read theirs from it)."""
        exc = cls.__new__(cls)
        GuardError.__init__(exc, message)
        return exc


class InvalidInput(GuardError):
    """A malformed request; ``fields`` names the fields at fault where they are known."""

    status_code = 400
    grpc_code = "INVALID_ARGUMENT"
    reason = "INVALID_INPUT"

    def __init__(self, message: str, *, fields: Iterable[FieldViolation] = ()) -> None:
        super().__init__(message)
        self.fields: tuple[FieldViolation, ...] = tuple(fields)

    @classmethod
    def field(cls, field: str, description: str, message: str | None = None) -> InvalidInput:
        """One wrong field, with the message ``"{field} {description}"`` unless given."""
        return cls(message or f"{field} {description}", fields=[FieldViolation(field, description)])

    @classmethod
    def decoded(cls, message: str, metadata: Mapping[str, str]) -> GuardError:
        exc = super().decoded(message, metadata)
        assert isinstance(exc, InvalidInput)
        exc.fields = ()
        return exc


class RuleError(InvalidInput):
    """A rule file problem, reported as ``file:line:col: message``."""

    reason = "RULE_ERROR"

    def __init__(self, message: str, *, source: str = "<rules>", line: int = 0, col: int = 0) -> None:
        self.source, self.line, self.col, self.detail = source, line, col, message
        super().__init__(f"{source}:{line}:{col}: {message}")

    def error_metadata(self) -> dict[str, str]:
        return {"source": self.source, "line": str(self.line), "col": str(self.col)}

    @classmethod
    def decoded(cls, message: str, metadata: Mapping[str, str]) -> GuardError:
        exc = super().decoded(message, metadata)
        assert isinstance(exc, RuleError)
        exc.source = metadata.get("source", "<rules>")
        exc.line = int(metadata.get("line", "0") or 0)
        exc.col = int(metadata.get("col", "0") or 0)
        exc.detail = message
        return exc


class NotFound(GuardError):
    status_code = 404
    grpc_code = "NOT_FOUND"
    reason = "NOT_FOUND"


class Conflict(GuardError):
    status_code = 409
    grpc_code = "FAILED_PRECONDITION"
    reason = "CONFLICT"


class TooLarge(GuardError):
    status_code = 413
    # OUT_OF_RANGE, not RESOURCE_EXHAUSTED (which clients retry as a quota): the request is over a configured
    # limit and will never succeed as sent; see the module docstring.
    grpc_code = "OUT_OF_RANGE"
    reason = "TOO_LARGE"


class Unauthenticated(GuardError):
    status_code = 401
    grpc_code = "UNAUTHENTICATED"
    reason = "UNAUTHENTICATED"


class Forbidden(GuardError):
    status_code = 403
    grpc_code = "PERMISSION_DENIED"
    reason = "FORBIDDEN"


class RateLimited(GuardError):
    """Over a rate limit; ``retry_after_s`` is when the request would be accepted, where known (sent as
    gRPC ``RetryInfo`` and the HTTP ``Retry-After`` header)."""

    status_code = 429
    grpc_code = "RESOURCE_EXHAUSTED"
    reason = "RATE_LIMITED"
    retryable = True

    def __init__(self, message: str, *, retry_after_s: float | None = None) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s

    @classmethod
    def decoded(cls, message: str, metadata: Mapping[str, str]) -> GuardError:
        exc = super().decoded(message, metadata)
        assert isinstance(exc, RateLimited)
        exc.retry_after_s = None
        return exc


class NotReady(GuardError):
    status_code = 503
    grpc_code = "UNAVAILABLE"
    reason = "NOT_READY"
    retryable = True


class DeadlineExceeded(GuardError):
    status_code = 504
    grpc_code = "DEADLINE_EXCEEDED"
    reason = "DEADLINE_EXCEEDED"


#: The table, one row per class (the module docstring shows it). Where two classes share a code or a status,
#: the first listed is the one a detail-less answer decodes as.
ERRORS: tuple[type[GuardError], ...] = (
    InvalidInput,
    RuleError,
    Unauthenticated,
    Forbidden,
    NotFound,
    Conflict,
    TooLarge,
    RateLimited,
    GuardError,
    NotReady,
    DeadlineExceeded,
)

_BY_NAME = {cls.__name__: cls for cls in ERRORS}
_BY_REASON = {cls.reason: cls for cls in ERRORS}
_BY_HTTP: dict[int, type[GuardError]] = {}
_BY_GRPC: dict[str, type[GuardError]] = {}
for _cls in ERRORS:
    _BY_HTTP.setdefault(_cls.status_code, _cls)
    _BY_GRPC.setdefault(_cls.grpc_code, _cls)
# gRPC answers RESOURCE_EXHAUSTED itself, without details, for a message over the server's size limit; this
# project's servers always attach ErrorInfo to a rate limit. So a bare RESOURCE_EXHAUSTED is a too-large
# request (or an old server, where not retrying a rate limit is the safe reading), never a retry.
_BY_GRPC["RESOURCE_EXHAUSTED"] = TooLarge


def by_reason(reason: str) -> type[GuardError] | None:
    """The class of an ``ErrorInfo`` reason (domain :data:`DOMAIN`); None for one this table lacks."""
    return _BY_REASON.get(reason)


def by_name(name: str) -> type[GuardError] | None:
    """The class of a REST error body's ``error`` (the class name); None for one this table lacks."""
    return _BY_NAME.get(name)


def by_grpc_code(code: str) -> type[GuardError]:
    """The class of a gRPC status code name that came without details (see the module docstring)."""
    return _BY_GRPC.get(code, GuardError)


def by_http_status(status: int) -> type[GuardError]:
    """The class of an HTTP status whose body names no known error class."""
    return _BY_HTTP.get(status, GuardError)


def error_name(status: int) -> str | None:
    """The class name the REST side uses for an HTTP status the framework answers itself (404, 413, ...)."""
    cls = _BY_HTTP.get(status)
    return cls.__name__ if cls is not None and cls is not GuardError else None
