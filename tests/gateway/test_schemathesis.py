"""Property tests of the gateway's REST API against its own OpenAPI description (schemathesis, in process).

Every operation in the schema is called with generated requests as tenant ``acme``: no response may be a 5xx,
and every response must be documented: its status code, content type and body.
"""

from __future__ import annotations

from typing import Any

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from services.core.settings import ServerSettings
from services.gateway.rest import create_app
from tests.gateway.conftest import auth, make_core

APP = create_app(ServerSettings(max_body_bytes=64 * 1024), make_core())
schema = schemathesis.openapi.from_asgi("/openapi.json", APP)


CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]


@schema.parametrize()
@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
)
def test_api_conforms_to_its_schema(case: Any) -> None:
    case.call_and_validate(headers=auth("acme"), checks=CHECKS)


def test_every_operation_is_covered_and_documents_its_errors() -> None:
    operations = {f"{op.method.upper()} {op.path}" for op in (r.ok() for r in schema.get_all_operations())}
    assert operations >= {
        "POST /v1/guard/check",
        "POST /v1/guard/check:batch",
        "POST /v1/sessions/{session_id}:reset",
        "GET /health/live",
        "GET /health/ready",
        "GET /health/deps",
        "GET /metrics",
        "GET /v1/rules",
        "POST /v1/rules:reload",
    }
    spec = APP.openapi()
    for path, item in spec["paths"].items():
        for method, operation in item.items():
            responses = operation["responses"]
            assert "422" not in responses, f"{method} {path}"  # malformed requests are answered with 400
            if method == "post":
                assert {"400", "401", "403", "413"} <= set(responses), f"{method} {path}"
                assert responses["400"]["content"]["application/json"]["schema"] == {
                    "$ref": "#/components/schemas/ErrorBody"
                }
    assert "HTTPValidationError" not in spec["components"]["schemas"]
