"""One JSON encoding of a decision, shared by the REST response and the inspector's record: byte for byte
what pydantic writes for each, and never stale."""

from __future__ import annotations

import time

from services.core.domain import Step
from services.gateway.core import GatewayCore
from services.gateway.history import HistoryEntry, StepSummary, record_json
from services.gateway.schema import CheckInput, CheckResponse
from tests.gateway.conftest import make_core
from tests.gateway.test_rest_hot import STEP as RED


async def _decide(core: GatewayCore, **fields: object) -> tuple[Step, CheckResponse]:
    step = Step.model_validate(RED | fields)
    return step, await core.check("acme", CheckInput(step))


async def test_the_response_and_the_record_are_pydantics_encodings() -> None:
    core = make_core(history_store="off")
    for step, response in [
        await _decide(core),  # a violation, revised
        await _decide(core, seq=2, timestamp=0.5, environment={"traffic_light": "green"}),
    ]:
        entry = HistoryEntry(
            seq=response.seq,
            at=time.time(),
            trace_id=response.trace_id,
            step=StepSummary.of(step),
            decision=response,
        )
        assert entry.decision is response  # the record holds the response itself, and so its encoding
        unshared = record_json(entry)  # not encoded yet (a gRPC answer): one pass
        assert response.encoded_decision() is None
        assert response.response_json() == response.model_dump_json(by_alias=True).encode()
        assert response.encoded_decision() is not None  # the REST body's encoding, now shared
        assert record_json(entry) == unshared == entry.model_dump_json(by_alias=True)
        assert '"trace_id"' not in record_json(entry).partition('"decision":')[2]  # a Decision, as before


async def test_a_copy_encodes_itself() -> None:
    _, response = await _decide(make_core(history_store="off"))
    before = response.response_json()
    copied = response.model_copy(update={"seq": 7})
    assert b'"seq":7' in copied.response_json() and b'"seq":1' in before
    assert copied.response_json() == copied.model_dump_json(by_alias=True).encode()
