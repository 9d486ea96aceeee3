"""The client's google.rpc mirror (proto/guardad/client/v1/rpc_status.proto) is wire-compatible with the real
messages the servers send: every field it declares has the real field's number, type and cardinality (a drift
would decode garbage or nothing), and a status the servers encode decodes to the same values."""

from __future__ import annotations

import pytest
from google.protobuf.descriptor import Descriptor
from google.rpc import error_details_pb2, status_pb2

from guardad_client._proto.guardad.client.v1 import rpc_status_pb2

PAIRS = [
    (rpc_status_pb2.Status, status_pb2.Status),
    (rpc_status_pb2.ErrorInfo, error_details_pb2.ErrorInfo),
    (rpc_status_pb2.RetryInfo, error_details_pb2.RetryInfo),
    (rpc_status_pb2.BadRequest, error_details_pb2.BadRequest),
    (rpc_status_pb2.BadRequest.FieldViolation, error_details_pb2.BadRequest.FieldViolation),
]


def _shape(descriptor: Descriptor) -> dict[str, tuple[int, int, bool, str]]:
    # A message-typed field is compared by its type's name, except the mirror's own (checked pairwise above).
    return {
        f.name: (
            f.number,
            f.type,
            f.is_repeated,
            f.message_type.name if f.message_type is not None else "",
        )
        for f in descriptor.fields
    }


@pytest.mark.parametrize(("mirror", "real"), PAIRS, ids=[real.DESCRIPTOR.full_name for _, real in PAIRS])
def test_every_mirrored_field_matches_the_real_one(mirror: type, real: type) -> None:
    ours, theirs = _shape(mirror.DESCRIPTOR), _shape(real.DESCRIPTOR)
    assert ours, "an empty mirror"
    assert {name: theirs.get(name) for name in ours} == ours


def test_a_real_status_reads_through_the_mirror() -> None:
    info = error_details_pb2.ErrorInfo(reason="RULE_ERROR", domain="guardad", metadata={"line": "3"})
    bad = error_details_pb2.BadRequest(
        field_violations=[error_details_pb2.BadRequest.FieldViolation(field="step.seq", description="bad")]
    )
    retry = error_details_pb2.RetryInfo()
    retry.retry_delay.FromMilliseconds(1500)
    status = status_pb2.Status(code=3, message="nope")
    for detail in (info, bad, retry):
        status.details.add().Pack(detail)
    mirrored = rpc_status_pb2.Status.FromString(status.SerializeToString())
    assert (mirrored.code, mirrored.message) == (3, "nope")
    read_info = rpc_status_pb2.ErrorInfo.FromString(mirrored.details[0].value)
    assert (read_info.reason, read_info.domain, dict(read_info.metadata)) == (
        "RULE_ERROR",
        "guardad",
        {"line": "3"},
    )
    read_bad = rpc_status_pb2.BadRequest.FromString(mirrored.details[1].value)
    assert [(v.field, v.description) for v in read_bad.field_violations] == [("step.seq", "bad")]
    assert rpc_status_pb2.RetryInfo.FromString(mirrored.details[2].value).retry_delay.ToMilliseconds() == 1500
    assert [d.type_url.rpartition("/")[2] for d in mirrored.details] == [
        "google.rpc.ErrorInfo",
        "google.rpc.BadRequest",
        "google.rpc.RetryInfo",
    ]
