"""The Python client against real servers: REST (uvicorn) and gRPC (grpc.aio), sync and async."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest

from guardad_client import AsyncGuardClient, GuardClient
from services.core.errors import Conflict, Forbidden, InvalidInput, NotReady, RateLimited
from services.gateway.grpc_service import create_grpc_server
from tests.gateway.conftest import KEYS, make_core

RED = {
    "session_id": "c1",
    "seq": 1,
    "timestamp": 0.0,
    "action": {"text": "speed up"},
    "environment": {"traffic_light": "red"},
}


async def test_async_rest_client(live_server: str) -> None:
    async with AsyncGuardClient(live_server, api_key=KEYS["acme"]) as guard:
        d = await guard.check(RED)
        assert d.violation and d.action.longitudinal == "decelerate"  # red: the closest to "speed up" allowed
        again = await guard.check(RED)  # a safe retry: same decision
        assert again.action == d.action and again.violated == d.violated
        with pytest.raises(Conflict):
            await guard.check({**RED, "environment": {"traffic_light": "green"}})
        items = await guard.check_batch([{**RED, "seq": 2}, {**RED, "seq": 1, "action": {"text": "stop"}}])
        assert items[0].decision is not None and items[1].status == 409
        assert await guard.reset("c1")
    async with AsyncGuardClient(live_server, api_key="wrong") as guard:
        with pytest.raises(Forbidden):
            await guard.check(RED)


async def test_sync_rest_client_in_a_thread(live_server: str) -> None:
    def run() -> tuple[str, bool, bool]:
        with GuardClient(live_server, api_key=KEYS["rival"]) as guard:
            d = guard.check({**RED, "session_id": "sync"})
            guard.check({**RED, "session_id": "fleet/car?7"})  # reserved characters in the id
            return d.action.longitudinal, guard.reset("sync"), guard.reset("fleet/car?7")

    assert await asyncio.to_thread(run) == ("decelerate", True, True)


async def test_unreachable_server_is_not_ready_after_retries() -> None:
    async with AsyncGuardClient(
        "http://127.0.0.1:9", api_key="k", retries=1, backoff_s=0.01, timeout_s=0.5
    ) as g:
        with pytest.raises(NotReady, match="cannot reach"):
            await g.check(RED)


@pytest.fixture
async def grpc_target() -> AsyncIterator[str]:
    server, port = create_grpc_server(make_core(rate_limit_rps=0.001, rate_limit_burst=2), "127.0.0.1:0")
    await server.start()
    try:
        yield f"127.0.0.1:{port}"
    finally:
        await server.stop(None)


async def test_grpc_clients(grpc_target: str) -> None:
    async with AsyncGuardClient(
        transport="grpc", grpc_target=grpc_target, api_key=KEYS["acme"], retries=0
    ) as guard:
        d = await guard.check(RED)
        assert d.violation and d.violated[0].constraint == "stop_for_red" and d.trace_id
        assert await guard.reset("c1")

    def run() -> str:
        with GuardClient(transport="grpc", grpc_target=grpc_target, api_key=KEYS["acme"], retries=0) as guard:
            return guard.check({**RED, "seq": 2}).action.longitudinal

    assert await asyncio.to_thread(run) == "decelerate"
    async with AsyncGuardClient(
        transport="grpc", grpc_target=grpc_target, api_key=KEYS["acme"], retries=0
    ) as guard:
        with pytest.raises(RateLimited):
            await guard.check({**RED, "seq": 3})


@pytest.fixture
async def open_grpc_target() -> AsyncIterator[str]:
    """A gateway's gRPC server without a rate limit."""
    server, port = create_grpc_server(make_core(rate_limit_rps=0), "127.0.0.1:0")
    await server.start()
    try:
        yield f"127.0.0.1:{port}"
    finally:
        await server.stop(None)


def _steps(session: str, seqs: range) -> list[dict[str, object]]:
    return [{**RED, "session_id": session, "seq": s, "timestamp": s * 0.1} for s in seqs]


async def test_batch_over_grpc_is_check_batch(open_grpc_target: str) -> None:
    async with AsyncGuardClient(
        transport="grpc", grpc_target=open_grpc_target, api_key=KEYS["acme"]
    ) as guard:
        await guard.check({**RED, "session_id": "b"})
        items = await guard.check_batch(
            [{**RED, "session_id": "b", "seq": 2}, {**RED, "session_id": "b", "action": {"text": "stop"}}]
        )
    decided, stale = items
    assert decided.decision is not None and decided.decision.seq == 2 and decided.status == 200
    assert stale.decision is None and (stale.error, stale.status) == ("Conflict", 409) and stale.detail


async def test_stream_session_is_an_async_iterator(open_grpc_target: str) -> None:
    async def steps() -> AsyncIterator[dict[str, object]]:  # an async source, as a camera loop would be
        for step in _steps("s1", range(1, 5)):
            yield step

    async with AsyncGuardClient(
        transport="grpc", grpc_target=open_grpc_target, api_key=KEYS["acme"]
    ) as guard:
        seqs = [d.seq async for d in guard.stream(steps())]
        assert seqs == [1, 2, 3, 4]
        # The first failed step ends the stream with its error, after the decisions before it.
        got: list[int] = []
        with pytest.raises(Conflict):
            async for d in guard.stream([*_steps("s1", range(5, 7)), {**RED, "session_id": "s1", "seq": 2}]):
                got.append(d.seq)
        assert got == [5, 6]
        # A step that has no place in the message ends it too, after the ones before it, as InvalidInput.
        got = []
        with pytest.raises(InvalidInput, match="nonsense"):
            async for d in guard.stream(
                [*_steps("s2", range(1, 3)), {**RED, "session_id": "s2", "nonsense": 1}]
            ):
                got.append(d.seq)
        assert got == [1, 2]
        # Leaving early cancels the stream; the client stays usable.
        async for _ in guard.stream(_steps("s3", range(1, 100))):
            break
        assert (await guard.check({**RED, "session_id": "s3", "seq": 200})).seq == 200


async def test_sync_stream_and_batch(open_grpc_target: str) -> None:
    def run() -> tuple[list[int], list[int]]:
        with GuardClient(transport="grpc", grpc_target=open_grpc_target, api_key=KEYS["rival"]) as guard:
            streamed = [d.seq for d in guard.stream(_steps("sync", range(1, 4)))]
            batch = guard.check_batch(_steps("sync", range(4, 6)))
            return streamed, [i.decision.seq for i in batch if i.decision is not None]

    assert await asyncio.to_thread(run) == ([1, 2, 3], [4, 5])


async def test_a_step_may_carry_its_options_and_frame_as_the_rest_body_does(
    live_server: str, open_grpc_target: str
) -> None:
    step = {**RED, "options": {"strategy": "conservative"}}
    async with AsyncGuardClient(live_server, api_key=KEYS["acme"]) as rest:
        by_rest = await rest.check({**step, "session_id": "o1"})
    async with AsyncGuardClient(transport="grpc", grpc_target=open_grpc_target, api_key=KEYS["acme"]) as grpc:
        by_grpc = await grpc.check({**step, "session_id": "o1"})
        with pytest.raises(InvalidInput, match="unknown options") as unknown:
            await grpc.check(RED, options={"speed": 3})
        assert unknown.value.fields[0].field == "options.speed"
        # A frame reaches a gateway without perception over both transports alike: refused, naming it.
        with pytest.raises(InvalidInput):
            await grpc.check({**RED, "seq": 9, "entities": []}, frame=b"\xff\xd8\xff")
    assert by_rest.strategy == by_grpc.strategy == "conservative"
    assert by_rest.action == by_grpc.action


async def test_the_client_reads_what_the_server_writes() -> None:
    """The client's dataclasses have the server's fields, and read its answers over both transports back to
    the same JSON (the CLI prints either)."""
    from dataclasses import fields

    from guardad_client import BatchItem as ClientBatchItem
    from guardad_client import CheckResponse as ClientResponse
    from guardad_client._wire import response
    from services.gateway.grpc_service import response_to_proto
    from services.gateway.schema import BatchItem, CheckInput, CheckResponse
    from services.gateway.schema import CheckOptions as ServerOptions

    assert [f.name for f in fields(ClientResponse)] == list(CheckResponse.model_fields)
    assert [f.name for f in fields(ClientBatchItem)] == list(BatchItem.model_fields)
    from guardad_client._wire import OPTION_NAMES

    assert list(OPTION_NAMES) == list(ServerOptions.model_fields)
    core = make_core()
    from services.core.domain import Step

    decision = await core.check("acme", CheckInput(Step.model_validate(RED)))
    data = decision.model_dump(mode="json")
    assert ClientResponse.from_dict(data).to_dict() == data
    assert response(response_to_proto(decision)).to_dict() == data
    assert ClientResponse.from_dict({**data, "added_later": 1}).to_dict() == data  # a newer server's answer
    await core.close()


FULL_STEP = {
    "session_id": "full",
    "seq": 7,
    "timestamp": 0.7,
    "action": {"text": "B", "options": {"A": "stop", "B": "turn left"}},
    "entities": [
        {
            "id": "p1",
            "class": "pedestrian",
            "position": [12.0, 1.5],
            "velocity": [0.0, -1.2],
            "box": [10.0, 20.0, 30.0, 80.0],
            "score": 0.9,
        },
        {"class": "car", "region": "left"},
    ],
    "environment": {"traffic_light": "green", "signs": ["yield", "slow"]},
    "ego": {
        "speed": 6.0,
        "path": [[0.0, 0.0], [10.0, 2.0]],
        "in_junction": False,
        "horizon_s": 0.5,
        "yaw_rate": -0.2,
    },
    "query": "What should the ego vehicle do?",
}


def test_a_step_reaches_the_server_the_same_over_both_transports() -> None:
    """Every field of a step, its frame and options arrive as the same input whether the client sent the REST
    body or the gRPC message (the server's own readers of each)."""
    from guardad_client._wire import grpc_request, rest_body
    from services.gateway.grpc_service import input_from_proto
    from services.gateway.schema import CheckRequest

    frame, options = b"\x89PNG", {"n": 2, "strategy": "conservative", "resubmit": True}
    by_rest = CheckRequest.model_validate(rest_body(FULL_STEP, frame, "png", options)).as_input(1 << 20)
    by_grpc = input_from_proto(grpc_request(FULL_STEP, frame, "png", options))
    assert by_rest == by_grpc
    assert by_grpc.step.entities[0].box == (10.0, 20.0, 30.0, 80.0) and by_grpc.options.n == 2


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"entities": [{"class": "car", "position": [1.0]}]}, "step.entities.0.position"),
        ({"ego": {"path": [[0.0, 0.0], "far"]}}, "step.ego.path.1"),
        ({"environment": {"weather": "rain"}}, "step.environment.weather"),
        ({"action": "stop"}, "step.action"),
    ],
)
def test_a_step_without_a_place_in_the_message_is_refused_by_name(
    change: dict[str, object], field: str
) -> None:
    from guardad_client._wire import grpc_request

    with pytest.raises(InvalidInput) as refused:
        grpc_request({**RED, **change})
    assert refused.value.fields[0].field == field


def test_a_value_of_the_wrong_type_is_invalid_input() -> None:
    from guardad_client._wire import grpc_request

    with pytest.raises(InvalidInput, match="invalid step"):
        grpc_request({**RED, "seq": "one"})
