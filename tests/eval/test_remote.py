"""The closed loop against a real server on its defaults, as a third party's suite runs it (over REST, nothing
set for the simulator): it must decide as the in-process guard the evaluation runs with. Roundabout without a
path, noisy expert, seed 3: with the conflict corridor at the default lane's half width (1.75 m, where
highway-env's lanes are 4 m), a ring car that passes within 2.0 m of a 2 m wide ego's line was missed over REST
and the episode crashed there, not in process."""

from __future__ import annotations

from collections.abc import AsyncIterator

import pytest

from services.core.settings import ServerSettings
from services.eval.runner import Job, run_job
from services.gateway.app import build_gateway
from services.gateway.rest import create_app
from services.gateway.settings import GatewaySettings
from services.logic.settings import LogicSettings
from services.revision.settings import RevisionSettings
from tests.asgi import serving


@pytest.fixture
async def default_server() -> AsyncIterator[str]:
    """A real uvicorn serving the gateway on the server's defaults (auth off, windows in memory)."""
    core = await build_gateway(
        GatewaySettings(auth_disabled=True, perception=False),
        LogicSettings(store="memory"),
        RevisionSettings(),
    )
    try:
        async with serving(create_app(ServerSettings(), core)) as url:
            yield url
    finally:
        await core.close()


async def test_a_server_on_its_defaults_decides_as_the_in_process_guard(default_server: str) -> None:
    def outcome(episodes: list[object]) -> list[tuple[object, ...]]:
        keys = ("seed", "crashed", "steps", "mean_speed", "interventions", "reasons")
        return [tuple(getattr(e, k) for k in keys) for e in episodes]

    job = Job("roundabout-nopath", "expert:0.1", "guardad", (3,))
    remote = await run_job(Job(job.env, job.policy, job.mode, job.seeds, url=default_server))
    local = await run_job(job)
    assert outcome(remote) == outcome(local)
    assert not local[0].crashed and local[0].interventions > 0  # the guard acted, and the ego got through
