"""Shared helpers of the benchmarks: machine description, percentiles, result files."""

from __future__ import annotations

import json
import os
import platform
import statistics
from pathlib import Path
from typing import Any


def machine() -> dict[str, Any]:
    cpu = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }


def summary_us(samples_ns: list[int]) -> dict[str, float]:
    ordered = sorted(samples_ns)
    p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
    return {
        "n": len(ordered),
        "median_us": round(statistics.median(ordered) / 1000.0, 2),
        "p99_us": round(p99 / 1000.0, 2),
        "mean_us": round(statistics.fmean(ordered) / 1000.0, 2),
    }


def pin_to_one_core() -> bool:
    """Measure on one core, as the targets are stated; returns False where affinity is unsupported."""
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
        return True
    except (AttributeError, OSError):
        return False


def write(out_dir: Path, name: str, data: dict[str, Any], markdown: str) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{name}.json").write_text(json.dumps(data, indent=2) + "\n")
    (out_dir / f"{name}.md").write_text(markdown)


Runs = dict[str, dict[str, list[dict[str, Any]]]]  # config -> "<transport>_saturation|_open" -> driver runs


def side_by_side(runs: Runs, baseline: str, transports: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """Per ``transport/config``: the medians over rounds of a gateway measured in several configurations side
    by side (``bench/gateway.py``'s driver runs), each against ``baseline``'s. ``paired_ratio_to_<baseline>``
    is the median of the rounds' own ratios (each pair ran back to back: it cancels the machine's drift
    between rounds); the CPU per decision is what a CPU-bound server's throughput follows, and steadier than
    decisions/s on a shared machine."""

    def median(rs: list[dict[str, Any]], key: str) -> float:
        return round(statistics.median(float(r[key]) for r in rs), 2)

    def cpu_ms(sat: list[dict[str, Any]]) -> float:
        return statistics.median(r["server_cpu"] * 1000.0 / max(r["achieved_rps"], 1e-9) for r in sat)

    out: dict[str, dict[str, Any]] = {}
    for t in transports:
        base = runs[baseline][f"{t}_saturation"]
        base_rps, base_cpu = median(base, "achieved_rps"), cpu_ms(base)
        for config, by_kind in runs.items():
            sat, opened = by_kind[f"{t}_saturation"], by_kind[f"{t}_open"]
            rps = median(sat, "achieved_rps")
            paired = [
                a["achieved_rps"] / max(b["achieved_rps"], 1e-9) for a, b in zip(sat, base, strict=True)
            ]
            out[f"{t}/{config}"] = {
                "decisions_per_s": rps,
                f"ratio_to_{baseline}": round(rps / base_rps, 3),
                f"paired_ratio_to_{baseline}": round(statistics.median(paired), 3),
                "per_round_decisions_per_s": [r["achieved_rps"] for r in sat],
                "saturation_p99_ms": median(sat, "p99_ms"),
                "open_median_ms": median(opened, "median_ms"),
                "open_p99_ms": median(opened, "p99_ms"),
                "server_cpu_ms_per_decision": round(cpu_ms(sat), 3),
                f"cpu_ratio_to_{baseline}": round(cpu_ms(sat) / base_cpu, 3),
                "errors": sum(r["errors"] for r in sat + opened),
            }
    return out


def worst_cost(
    table: dict[str, dict[str, Any]], config: str, baseline: str, transports: tuple[str, ...], key: str
) -> tuple[float, float]:
    """The worst transport's cost of ``config`` against ``baseline``: throughput lost by the ratio ``key``
    (``ratio`` or ``paired_ratio``), and by the CPU per decision (the throughput lost at the same CPU)."""
    worst = min(table[f"{t}/{config}"][f"{key}_to_{baseline}"] for t in transports)
    cpu_worst = max(table[f"{t}/{config}"][f"cpu_ratio_to_{baseline}"] for t in transports)
    return round(1.0 - worst, 3), round(1.0 - 1.0 / cpu_worst, 3)


def baseline_tree(baseline: Path, into: Path) -> Path:
    """A source tree under ``into`` that imports ``baseline``'s services (e.g. a worktree of main) with this
    tree's benchmark code, so one run measures both servers side by side with the same driver and stages."""
    here = Path(__file__).resolve().parents[1]
    into.mkdir(parents=True, exist_ok=True)
    for name, source in (("services", baseline), ("bench", here), ("tests", here), ("models", here)):
        link = into / name
        if not link.exists():
            link.symlink_to((source / name).resolve(), target_is_directory=True)
    return into


def commit_of(tree: Path) -> str | None:
    """The commit a source tree is at (None outside git), to name a side-by-side run's baseline."""
    import subprocess

    done = subprocess.run(["git", "-C", str(tree), "rev-parse", "HEAD"], capture_output=True, text=True)
    return (done.stdout.strip() or None) if done.returncode == 0 else None
