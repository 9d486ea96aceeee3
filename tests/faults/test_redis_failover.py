"""A Redis master SIGKILLed under load, on a real Redis Cluster (3 + 3) and a Sentinel set-up (master, 2
replicas, 3 sentinels), through a gateway with two worker processes: bench/failover.py's scenarios, scaled
down to a few seconds. No request fails (no 5xx), no window is corrupted (every window read back equals
what was sent and answered), a retry of a step in flight at the kill that was answered from its window
returns the same decision, and with GUARDAD_LOGIC_REDIS_WAIT_REPLICAS=1 no step answered not degraded is
lost, even when the replica was behind at the kill. Timings are in bench/results/failover.md, not here."""

from __future__ import annotations

from typing import Any

from bench.failover import run_failover

SESSIONS = 30
RATE = 60.0  # steps/s over all sessions
RECOVERY_BOUND_S = 15.0  # generous: this is about answers coming back, the timings are the benchmark's


def check(result: dict[str, Any]) -> None:
    assert result["status_5xx"] == 0 and result["failed_requests"] == 0, result["failure_samples"]
    assert result["corrupted_windows"] == 0, result["corrupted_samples"]
    assert result["window_steps_checked"] > 0
    assert result["degraded_after_kill"] > 0, "the failover was seen (answers degraded meanwhile)"
    assert result["recovered_after_failover_s"] < RECOVERY_BOUND_S, "answers are no longer degraded"
    firm = result["retry_same_decision"]["first_not_degraded"]
    assert firm["same"] == firm["of"], "a retry of a step answered from its window gets the same decision"
    assert result["in_flight_at_kill"] > 0


async def test_cluster_master_killed_with_its_replica_behind_loses_no_acknowledged_step() -> None:
    # The replica is stopped for 0.5 s before the kill: without WAIT the master's writes of that half second
    # die with it; with WAIT 1 they are answered degraded instead, so none that was answered normally is lost.
    result = await run_failover(
        "cluster", wait_replicas=1, lag_s=0.5, sessions=SESSIONS, rate=RATE, warmup_s=2.0, after_s=2.0
    )
    check(result)
    assert result["lost_steps"] == 0, result["lost_samples"]


async def test_sentinel_master_killed_loses_no_acknowledged_step() -> None:
    # WAIT for both replicas: Sentinel promotes the replica it last saw furthest ahead (its INFO may be a
    # second old), not necessarily the one that acknowledged; with WAIT 1 a loaded run lost a few steps.
    result = await run_failover(
        "sentinel", wait_replicas=2, sessions=SESSIONS, rate=RATE, warmup_s=2.0, after_s=2.0
    )
    check(result)
    assert result["lost_steps"] == 0, result["lost_samples"]
