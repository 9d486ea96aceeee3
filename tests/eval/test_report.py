from __future__ import annotations

from pathlib import Path

from services.eval.metrics import Summary, wilson
from services.eval.report import load_summaries, markdown, plots, write


def _summary(mode: str, collisions: int) -> Summary:
    return Summary(
        env="highway-fast-v0", policy="expert_p0", mode=mode, episodes=10, collisions=collisions,
        collision_rate=collisions / 10, collision_ci=wilson(collisions, 10), mcnemar_b=None, mcnemar_c=None,
        mcnemar_p=None, mean_speed=21.0, distance=600.0, arrival_rate=None, steps=300, intervention_rate=0.05,
        revisions_per_step=0.05, flagged_per_step=0.05, requeries=0, reasons={"keep_distance": 3}, failures={},
        latency_p50_ms=1.0, latency_p99_ms=2.0,
    )  # fmt: skip


def test_plots_with_zero_collisions_and_a_sweep(tmp_path: Path) -> None:
    # A 0% rate has a Wilson lower bound a hair off 0.0 in floating point: error bars must stay non-negative.
    summaries = [_summary("off", 0), _summary("static", 0), _summary("n2", 1), _summary("guardad", 0)]
    paths = plots(summaries, tmp_path)
    assert all(p.stat().st_size > 1000 for p in paths)
    assert "| highway-fast-v0 | expert_p0 | n2 | 10 | 1 | 10.0%" in markdown(summaries)
    write(tmp_path, summaries, [], with_plots=False)
    assert load_summaries(tmp_path / "summary.json") == summaries
