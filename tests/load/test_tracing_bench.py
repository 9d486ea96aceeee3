"""The tracing benchmark's report (bench/tracing.py) from synthetic rounds: the paired ratio compares each
round's on/off measurements run back to back, so a machine slowing down between rounds does not count as cost
(measuring is `python -m bench tracing`'s job)."""

from __future__ import annotations

from typing import Any

from bench.tracing import CONFIGS, TRANSPORTS, _markdown, _summary


def _run(rps: float) -> dict[str, Any]:
    return {"achieved_rps": rps, "p99_ms": 10.0, "median_ms": 2.0, "server_cpu": 1.0, "errors": 0}


def test_paired_ratio_cancels_drift_between_rounds() -> None:
    # The machine halves its speed after the first rounds; tracing costs 2% in every round.
    speeds = [1000.0, 1000.0, 500.0, 500.0, 500.0, 500.0]
    runs = {
        c: {
            f"{t}_{kind}": [_run(s * (0.98 if c == "on" else 1.0)) for s in speeds]
            for t in TRANSPORTS
            for kind in ("saturation", "open")
        }
        for c in CONFIGS
    }
    summary = _summary(runs)
    summary["in_process_cost"], summary["in_process_target_met"] = 0.045, False  # as measure() adds them
    assert summary["rest/on"]["paired_ratio_to_off"] == 0.98
    assert summary["tracing_cost"] == 0.02 and summary["tracing_target_met"]
    # CPU per decision (the server was busy for the whole load period) rose by 1/0.98.
    assert summary["tracing_cpu_cost"] == 0.02
    report = _markdown(
        {
            "machine": {"cpu": "test cpu", "cores": 2, "python": "3.11"},
            "summary": summary,
            "pinned": True,
            "load_average_at_start": 0.5,
            "load_average_at_end": 0.7,
            "rounds": len(speeds),
            "concurrency": 32,
            "grpc_channels": 8,
            "saturation_s": 2.0,
            "open_rate": 100,
            "open_s": 2.0,
            "in_process": {
                "pairs": 300,
                "decisions_per_block": 20,
                "median_cpu_us": {"off": 1000.0, "on": 1045.0},
                "cost": 0.045,
            },
        }
    )
    assert "2.0% — met" in report and "| REST | on |" in report
    # The in-process measure is judged on its own: 4.5% misses the 3% target whatever the servers showed.
    assert "tracing costs **4.5%** — **missed** (target ≤ 3%)" in report
