"""A driving-model endpoint that hangs, answers garbage or answers unsafe actions, through the gateway: every
decision within its deadline (plus slack), the final action safe, and the fallbacks counted in /metrics."""

from __future__ import annotations

import gc
import time

import pytest

from services.core.domain import Action
from services.revision.settings import RevisionSettings
from tests.faults.conftest import gateway, metric, step
from tests.revision.fake_openai import FakeOpenAI

DEADLINE_MS = 300.0
# Scheduling and the transport on a loaded 2-core machine (a CI run once took 0.86 s for a 0.3 s deadline).
# The slack stays far below the model's own request timeout and the slow answer's 3 s, so a deadline that is
# not enforced still fails.
SLACK_S = 1.0
REQUEST_TIMEOUT_S = 5.0
UNSAFE = Action(lateral="straight", longitudinal="accelerate").index  # runs the red light


@pytest.mark.parametrize(
    ("script", "reasons"),
    [
        ("hang", {"deadline", "model_timeout"}),
        ("drip", {"deadline", "model_timeout"}),
        ("garbage", {"unparseable", "still_violating", "model_error"}),
        ("nojson,empty,null", {"unparseable", "still_violating", "model_error"}),
        (f"act{UNSAFE}", {"still_violating"}),
        (f"plain{UNSAFE},slow3000_{UNSAFE}", {"still_violating", "deadline", "model_timeout"}),
    ],
)
async def test_bad_model_answers_end_safe_within_the_deadline(
    fake_openai: FakeOpenAI, script: str, reasons: set[str]
) -> None:
    revision = RevisionSettings(
        model_url=fake_openai.base_url(script),
        deadline_ms=DEADLINE_MS,
        request_timeout_s=REQUEST_TIMEOUT_S,
        max_requeries=2,
    )
    async with gateway(revision=revision) as (client, _core):
        for seq in range(1, 4):
            gc.collect()  # a full collection of this long test process's heap must not fall inside the timing
            started = time.monotonic()
            r = await client.post(
                "/v1/guard/check",
                json=step("car", seq, red=True) | {"options": {"deadline_ms": DEADLINE_MS}},
            )
            elapsed = time.monotonic() - started
            assert r.status_code == 200, r.text
            d = r.json()
            assert elapsed < DEADLINE_MS / 1000.0 + SLACK_S, f"{script}: answered after {elapsed:.3f} s"
            assert d["violation"] and d["revised"]
            assert d["action"]["longitudinal"] in ("stop", "decelerate"), d["action"]
        metrics = (await client.get("/metrics")).text
    counted = sum(metric(metrics, "guardad_fallbacks_total", reason=r) for r in reasons)
    assert counted == 3, metrics
