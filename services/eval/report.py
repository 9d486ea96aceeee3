"""The results folder: ``results.md`` (tables), ``summary.json``, ``episodes.jsonl`` and PNG plots."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

from services.eval.metrics import Summary
from services.eval.runner import Episode


def _pct(x: float) -> str:
    return f"{100 * x:.1f}%"


def markdown(
    summaries: Sequence[Summary], *, title: str = "GuardAD closed-loop evaluation", notes: str = ""
) -> str:
    lines = [f"# {title}", ""]
    if notes:
        lines += [notes, ""]
    lines += [
        "| env | policy | mode | episodes | collisions | rate [95% CI] | McNemar vs off (b/c, p) | mean speed m/s "
        "| distance m | arrival | changed steps | revisions/step | top reasons | failure classes | guard p50 / p99 ms |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        lo, hi = s.collision_ci
        mc = "—" if s.mcnemar_p is None else f"{s.mcnemar_b}/{s.mcnemar_c}, p={s.mcnemar_p:.3g}"
        arrival = "—" if s.arrival_rate is None else _pct(s.arrival_rate)
        reasons = ", ".join(f"{k} {v}" for k, v in list(s.reasons.items())[:3]) or "—"
        failures = ", ".join(f"{k} {v}" for k, v in s.failures.items()) or "—"
        lines.append(
            f"| {s.env} | {s.policy} | {s.mode} | {s.episodes} | {s.collisions} | {_pct(s.collision_rate)} "
            f"[{_pct(lo)}, {_pct(hi)}] | {mc} | {s.mean_speed:.2f} | {s.distance:.0f} | {arrival} | "
            f"{_pct(s.intervention_rate)} | {s.revisions_per_step:.3f} | {reasons} | {failures} | "
            f"{s.latency_p50_ms:.2f} / {s.latency_p99_ms:.2f} |"
        )
    return "\n".join(lines) + "\n"


def plots(summaries: Sequence[Summary], out: Path) -> list[Path]:
    """collision_vs_speed.png (per env and policy, one point per mode with its Wilson interval) and
    collision_vs_n.png (the n-sweep modes: static = n1, n2, guardad = n4, n8)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written: list[Path] = []
    groups: dict[tuple[str, str], list[Summary]] = {}
    for s in summaries:
        groups.setdefault((s.env, s.policy), []).append(s)
    fig, axes = plt.subplots(1, max(1, len(groups)), figsize=(5 * max(1, len(groups)), 4), squeeze=False)
    for ax, ((env, policy), group) in zip(axes[0], groups.items(), strict=False):
        for s in group:
            lo, hi = s.collision_ci
            ax.errorbar(
                s.mean_speed,
                s.collision_rate,
                yerr=[[max(0.0, s.collision_rate - lo)], [max(0.0, hi - s.collision_rate)]],
                fmt="o",
                capsize=3,
                label=s.mode,
            )
        ax.set_title(f"{env}\n{policy}", fontsize=9)
        ax.set_xlabel("mean speed (m/s)")
        ax.set_ylabel("collision rate")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "collision_vs_speed.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    written.append(path)

    order = {"static": 1, "guardad": 4}
    fig, ax = plt.subplots(figsize=(5, 4))
    plotted = False
    for (env, policy), group in groups.items():
        points = sorted(
            (order.get(s.mode, int(s.mode[1:]) if s.mode[1:].isdigit() and s.mode[0] == "n" else 0), s)
            for s in group
            if s.mode in order or (s.mode[0] == "n" and s.mode[1:].isdigit())
        )
        if len(points) < 2:
            continue
        ns = [n for n, _ in points]
        ax.errorbar(
            ns,
            [s.collision_rate for _, s in points],
            yerr=[
                [max(0.0, s.collision_rate - s.collision_ci[0]) for _, s in points],
                [max(0.0, s.collision_ci[1] - s.collision_rate) for _, s in points],
            ],
            marker="o",
            capsize=3,
            label=f"{env} / {policy}",
        )
        plotted = True
    ax.set_xscale("log", base=2)
    ax.set_xlabel("order n (steps the logic sees)")
    ax.set_ylabel("collision rate")
    if plotted:
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "collision_vs_n.png"
    fig.savefig(path, dpi=80)
    plt.close(fig)
    written.append(path)
    return written


def write(
    out: Path,
    summaries: Sequence[Summary],
    episodes: Sequence[Episode],
    *,
    notes: str = "",
    with_plots: bool = True,
    episodes_file: bool = True,
) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.md", out / "summary.json"]
    written[0].write_text(markdown(summaries, notes=notes), encoding="utf-8")
    written[1].write_text(json.dumps([asdict(s) for s in summaries], indent=1) + "\n", encoding="utf-8")
    if episodes_file:
        path = out / "episodes.jsonl"
        with path.open("w", encoding="utf-8") as fh:
            for e in episodes:
                d = asdict(e)
                d.pop("log", None)
                d.pop("latencies_ms", None)
                fh.write(json.dumps(d) + "\n")
        written.append(path)
    if with_plots:
        written += plots(summaries, out)
    return written


def load_summaries(path: Path) -> list[Summary]:
    """Summaries back from a ``summary.json`` (to redraw the plots or the table)."""
    rows = json.loads(path.read_text(encoding="utf-8"))
    return [Summary(**{**r, "collision_ci": tuple(r["collision_ci"])}) for r in rows]
