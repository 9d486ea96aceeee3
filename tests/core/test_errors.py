"""The one error table (guardad_client.errors, re-exported by services.core.errors): it covers every GuardError subclass, its (code, reason) pairs
are distinct, the docs show it as it is, and a detail-less answer decodes as documented."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import grpc
import pytest

import guardad_client.errors
import services.gateway.app  # noqa: F401  (loads the gateway and, through it, every service's errors)
from services.core import errors
from services.core.errors import ERRORS, GuardError

ROOT = Path(__file__).resolve().parents[2]


def _loaded_subclasses(cls: type[GuardError]) -> set[type[GuardError]]:
    found = set()
    for sub in cls.__subclasses__():
        if sub.__module__.startswith(("services.", "clients.", "guardad_client.")):
            found |= {sub, *_loaded_subclasses(sub)}
    return found


def _declared_subclasses() -> set[str]:
    """Names of the classes the project's source derives from a GuardError class, found by reading it (so a
    module these tests do not import still counts)."""
    names = {cls.__name__ for cls in ERRORS}
    found: set[str] = set()
    grown = True
    trees = [ast.parse(p.read_text()) for d in ("services", "clients") for p in (ROOT / d).rglob("*.py")]
    while grown:
        grown = False
        for tree in trees:
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef) and node.name not in found:
                    bases = {
                        b.attr if isinstance(b, ast.Attribute) else getattr(b, "id", "") for b in node.bases
                    }
                    if bases & (names | found | {"GuardError"}):
                        found.add(node.name)
                        grown = True
    return found


def test_the_table_covers_every_guard_error_subclass() -> None:
    assert _loaded_subclasses(GuardError) <= set(ERRORS)
    assert _declared_subclasses() == {cls.__name__ for cls in ERRORS} - {"GuardError"}
    assert GuardError in ERRORS and len(set(ERRORS)) == len(ERRORS)


def test_each_class_has_its_own_row_and_distinct_code_reason_pairs() -> None:
    pairs = [(cls.grpc_code, cls.reason) for cls in ERRORS]
    assert len(set(pairs)) == len(pairs)
    assert len({cls.reason for cls in ERRORS}) == len(ERRORS)
    for cls in ERRORS:
        assert "reason" in vars(cls), f"{cls.__name__} inherits its reason"
        expected = "INTERNAL" if cls is GuardError else re.sub(r"(?<!^)(?=[A-Z])", "_", cls.__name__).upper()
        assert cls.reason == expected
        assert cls.grpc_code in grpc.StatusCode.__members__
        assert errors.by_reason(cls.reason) is cls


def test_codes_are_shared_only_by_a_class_and_its_base() -> None:
    by_code: dict[str, list[type[GuardError]]] = {}
    for cls in ERRORS:
        by_code.setdefault(cls.grpc_code, []).append(cls)
    shared = {code: classes for code, classes in by_code.items() if len(classes) > 1}
    assert shared == {"INVALID_ARGUMENT": [errors.InvalidInput, errors.RuleError]}
    assert errors.TooLarge.grpc_code != errors.RateLimited.grpc_code
    assert errors.TooLarge.grpc_code == "OUT_OF_RANGE"


def test_only_rate_limits_and_unavailability_are_retryable() -> None:
    assert {cls for cls in ERRORS if cls.retryable} == {errors.RateLimited, errors.NotReady}


@pytest.mark.parametrize(
    ("code", "cls"),
    [
        ("INVALID_ARGUMENT", errors.InvalidInput),  # not RuleError: the base class
        ("OUT_OF_RANGE", errors.TooLarge),
        ("RESOURCE_EXHAUSTED", errors.TooLarge),  # bare: gRPC's own message-size limit; never a retry
        ("UNAVAILABLE", errors.NotReady),
        ("DEADLINE_EXCEEDED", errors.DeadlineExceeded),
        ("FAILED_PRECONDITION", errors.Conflict),
        ("UNKNOWN", GuardError),
    ],
)
def test_a_code_without_details_decodes_as_documented(code: str, cls: type[GuardError]) -> None:
    assert errors.by_grpc_code(code) is cls


def test_http_statuses_and_names() -> None:
    assert errors.by_http_status(400) is errors.InvalidInput
    assert errors.by_http_status(413) is errors.TooLarge and errors.by_http_status(429) is errors.RateLimited
    assert errors.by_name("RuleError") is errors.RuleError and errors.by_name("KeyError") is None
    assert errors.error_name(404) == "NotFound" and errors.error_name(500) is None


def test_the_docstring_and_readme_show_the_table_as_it_is() -> None:
    assert errors.GuardError is guardad_client.errors.GuardError  # one table, re-exported
    doc = guardad_client.errors.__doc__ or ""  # where the table lives
    readme = (ROOT / "README.md").read_text()
    for cls in ERRORS:
        row = (
            rf"^{cls.__name__}\s+{cls.status_code}\s+{cls.grpc_code}\s+{cls.reason}\s+"
            rf"{'yes' if cls.retryable else 'no'}\s"
        )
        assert re.search(row, doc, re.MULTILINE), cls.__name__
        readme_row = (
            rf"^\| `{cls.__name__}` \| {cls.status_code} \| `{cls.grpc_code}` \| `{cls.reason}` \| "
            rf"{'yes' if cls.retryable else 'no'}"
        )
        assert re.search(readme_row, readme, re.MULTILINE), cls.__name__


def test_decoded_errors_keep_their_class_attributes() -> None:
    rule = errors.RuleError.decoded("r.mln:3:4: bad", {"source": "r.mln", "line": "3", "col": "4"})
    assert isinstance(rule, errors.RuleError) and (rule.source, rule.line, rule.col) == ("r.mln", 3, 4)
    assert rule.message == "r.mln:3:4: bad" and rule.fields == ()
    limited = errors.RateLimited.decoded("slow down", {})
    assert isinstance(limited, errors.RateLimited) and limited.retry_after_s is None
