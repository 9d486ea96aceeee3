"""The error taxonomy and its one table, as the services use it: the classes and lookups of
:mod:`guardad_client.errors`, re-exported. The table lives in the client's distribution, the one package both
the servers and the vehicle-side client have (the client must not need the servers), so there is one copy of
every row: class, HTTP status, gRPC code, reason, retryable. Its docstring shows the table."""

from guardad_client.errors import (
    DOMAIN,
    ERRORS,
    Conflict,
    DeadlineExceeded,
    FieldViolation,
    Forbidden,
    GuardError,
    InvalidInput,
    NotFound,
    NotReady,
    RateLimited,
    RuleError,
    TooLarge,
    Unauthenticated,
    by_grpc_code,
    by_http_status,
    by_name,
    by_reason,
    error_name,
)

__all__ = [
    "DOMAIN",
    "ERRORS",
    "Conflict",
    "DeadlineExceeded",
    "FieldViolation",
    "Forbidden",
    "GuardError",
    "InvalidInput",
    "NotFound",
    "NotReady",
    "RateLimited",
    "RuleError",
    "TooLarge",
    "Unauthenticated",
    "by_grpc_code",
    "by_http_status",
    "by_name",
    "by_reason",
    "error_name",
]
