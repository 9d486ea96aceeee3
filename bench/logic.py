"""Logic benchmark: per-step time of predicates + Z_t + nMLN + violation check, n=4 and 20 entities.

Baselines in the same run: the same steps at n=1 (first-order checking, no window), and the cost of validating
the step's JSON into the domain model (which every transport pays anyway).

``python -m bench.logic compare --baseline PATH`` times this checkout (compiled, and its pure-Python source)
against another checkout of the code (e.g. a worktree of main), interleaved process by process on the same steps
(``bench/logic_worker.py``), and writes ``logic_compare.md`` / ``.json`` (``--name`` another file name);
``--baseline-rev REV`` checks a revision of this repository out for it instead (e.g. ``1bbf4a7^``, the logic
before issue #13's physics: ``logic_vs_issue13``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import orjson

from bench.common import machine, pin_to_one_core, summary_us, write
from services.core.domain import Step
from services.logic.engine import SafetyLogic, StepRecord
from services.logic.native import compiled_modules
from services.logic.settings import LogicSettings

ROOT = Path(__file__).resolve().parents[1]

CLASSES = ["car", "car", "truck", "bus", "pedestrian", "cyclist", "motorcycle"]
LIGHTS = ["green", "green", "red", "yellow", "none"]


def make_steps(count: int, entities: int, seed: int = 7) -> list[dict[str, Any]]:
    rng = random.Random(seed)
    steps = []
    for seq in range(1, count + 1):
        ents = []
        for i in range(entities):
            ents.append(
                {
                    "id": f"t{i}",
                    "class": CLASSES[i % len(CLASSES)],
                    "position": [rng.uniform(-20, 60), rng.uniform(-9, 9)],
                    "velocity": [rng.uniform(-12, 4), rng.uniform(-1.5, 1.5)],
                }
            )
        steps.append(
            {
                "session_id": "bench",
                "seq": seq,
                "timestamp": seq * 0.1,
                "action": {
                    "lateral": "straight",
                    "longitudinal": rng.choice(["keep", "accelerate", "decelerate"]),
                },
                "entities": ents,
                "environment": {"traffic_light": rng.choice(LIGHTS)},
                "ego": {"speed": rng.uniform(0, 25)},
            }
        )
    return steps


def time_assess(logic: SafetyLogic, steps: list[Step], rounds: int) -> list[int]:
    """Per-step times (ns) of ``logic`` over ``rounds`` rounds of ``steps`` of one session, the first not counted."""
    return time_interleaved({"logic": logic}, steps, rounds)["logic"]


def time_interleaved(logics: dict[str, SafetyLogic], steps: list[Step], rounds: int) -> dict[str, list[int]]:
    """:func:`time_assess` for several logics at once, round by round in rotating order, so that a shared
    machine's load drifts over all of them alike (their ratio is the measurement)."""
    histories: dict[str, list[StepRecord]] = {name: [] for name in logics}
    samples: dict[str, list[int]] = {name: [] for name in logics}
    names = list(logics)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            logic, history, out = logics[name], histories[name], samples[name]
            keep = max(1, logic.settings.window_length - 1)
            for step in steps:
                t0 = time.perf_counter_ns()
                assessment = logic.assess(step, history)
                elapsed = time.perf_counter_ns() - t0
                if r > 0:  # the first round warms the memo caches, as a running server would be
                    out.append(elapsed)
                history.append(assessment.record)
                if len(history) > keep:
                    del history[0]
    return samples


def run(out_dir: Path, *, steps: int = 1000, rounds: int = 11, entities: int = 20) -> dict[str, Any]:
    pinned = pin_to_one_core()
    raw = make_steps(steps, entities)
    payloads = [orjson.dumps(s) for s in raw]
    parsed = [Step.model_validate_json(p) for p in payloads]
    n4 = SafetyLogic.from_settings(LogicSettings(order=4))
    n1 = SafetyLogic.from_settings(LogicSettings(order=1))
    # The same logic without the physics cues (RSS distances, actions over the horizon): the cost they add.
    no_physics = SafetyLogic.from_settings(LogicSettings(order=4, physics=False))
    compiled = compiled_modules()
    results: dict[str, Any] = {
        "machine": machine(),
        "pinned_to_one_core": pinned,
        "compiled": compiled,
        "entities_per_step": entities,
    }
    timed = time_interleaved({"n4": n4, "n1_baseline": n1, "n4_without_physics": no_physics}, parsed, rounds)
    results.update({name: summary_us(samples) for name, samples in timed.items()})
    validate: list[int] = []
    for p in payloads * 3:
        t0 = time.perf_counter_ns()
        Step.model_validate_json(p)
        validate.append(time.perf_counter_ns() - t0)
    results["json_validation_baseline"] = summary_us(validate)
    results["target_median_us"] = 200.0
    results["meets_target"] = results["n4"]["median_us"] <= 200.0
    # Issue #13: the physics may cost at most 1.3x the logic's step time without it, measured side by side.
    ratio = results["n4"]["median_us"] / results["n4_without_physics"]["median_us"]
    results["physics_ratio"] = round(ratio, 3)
    results["meets_physics_target"] = ratio <= 1.3
    m = results["machine"]
    md = (
        "# Logic benchmark\n\n"
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; pinned to one core: {pinned}.\n"
        f"Per step: {entities} entities, shipped rule set, steps of one session with its window; the three "
        "logics timed round by round in rotating order.\n"
        f"Compiled (mypyc) modules: {_compiled_text(compiled)}.\n\n"
        "| measurement | steps | median µs | p99 µs |\n|---|---|---|---|\n"
        f"| predicates + Z_t + nMLN + check, n=4 | {results['n4']['n']} | {results['n4']['median_us']} | "
        f"{results['n4']['p99_us']} |\n"
        f"| same, without the physics cues (baseline) | {results['n4_without_physics']['n']} | "
        f"{results['n4_without_physics']['median_us']} | {results['n4_without_physics']['p99_us']} |\n"
        f"| same, n=1 (first-order baseline) | {results['n1_baseline']['n']} | "
        f"{results['n1_baseline']['median_us']} | {results['n1_baseline']['p99_us']} |\n"
        f"| step JSON validation (baseline) | {results['json_validation_baseline']['n']} | "
        f"{results['json_validation_baseline']['median_us']} | {results['json_validation_baseline']['p99_us']} |\n\n"
        f"Target: median ≤ 200 µs on one core — {'met' if results['meets_target'] else 'NOT met'}.\n"
        f"Target (issue #13): the physics costs ≤ 1.3x the step without it — ratio {results['physics_ratio']}, "
        f"{'met' if results['meets_physics_target'] else 'NOT met'}.\n"
    )
    write(out_dir, "logic", results, md)
    return results


def _compiled_text(compiled: dict[str, bool]) -> str:
    on = [name.rsplit(".", 1)[1] for name, yes in compiled.items() if yes]
    return ", ".join(on) if on else "none (pure Python)"


def _time_tree(tree: Path, steps_path: Path, rounds: int, *, pure: bool = False) -> dict[str, float]:
    """One worker process on ``tree``'s code: medians (µs) with and without the physics."""
    command = [sys.executable, str(ROOT / "bench" / "logic_worker.py"), str(steps_path), str(rounds)]
    if pure:
        command.append("--pure")
    env = {**os.environ, "PYTHONPATH": str(tree)}
    done = subprocess.run(command, env=env, cwd=tree, capture_output=True, text=True, check=True)
    medians: dict[str, float] = json.loads(done.stdout.strip().splitlines()[-1])
    return medians


@contextlib.contextmanager
def checkout(rev: str) -> Iterator[Path]:
    """A temporary checkout of ``rev`` of this repository (a detached git worktree), its logic modules compiled
    where that revision compiles them (``setup.py``), removed afterwards."""
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "baseline"
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), rev],
            check=True,
            capture_output=True,
        )
        try:
            if (tree / "setup.py").exists():
                subprocess.run(
                    [sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
                    cwd=tree,
                    check=True,
                    capture_output=True,
                )
            yield tree
        finally:
            subprocess.run(
                ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True
            )


def compare(
    out_dir: Path,
    baseline: Path,
    *,
    pairs: int = 6,
    steps: int = 300,
    rounds: int = 4,
    entities: int = 20,
    results_name: str = "logic_compare",
    label: str | None = None,
) -> dict[str, Any]:
    """This checkout (compiled, and pure Python) against ``baseline``'s code, interleaved: each of ``pairs``
    rounds runs one worker per variant, in rotating order, on the same steps. Written to ``results_name``.md/.json;
    ``label`` names the baseline in them (default: its path)."""
    variants: dict[str, tuple[Path, bool]] = {
        "baseline": (baseline.resolve(), False),
        "this (compiled)": (ROOT, False),
        "this (pure Python)": (ROOT, True),
    }
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in variants}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        steps_path = Path(tmp) / "steps.jsonl"
        steps_path.write_bytes(b"\n".join(orjson.dumps(s) for s in make_steps(steps, entities)) + b"\n")
        names = list(variants)
        for k in range(pairs):
            for name in names[k % len(names) :] + names[: k % len(names)]:
                tree, pure = variants[name]
                runs[name].append(_time_tree(tree, steps_path, rounds, pure=pure))
    load_after = os.getloadavg()
    summary: dict[str, dict[str, float]] = {}
    for name, rs in runs.items():
        row: dict[str, float] = {}
        for clock in ("", "_cpu"):  # wall time, the worker thread's CPU time
            phys = statistics.median(r["physics" + clock] for r in rs)
            off = statistics.median(r["no_physics" + clock] for r in rs)
            row[f"physics{clock}_median_us"] = round(phys, 2)
            row[f"no_physics{clock}_median_us"] = round(off, 2)
            row[f"physics_ratio{clock}"] = round(phys / off, 3)
            # Paired within each worker: the ratio of its two medians, then the median of those.
            row[f"physics_ratio{clock}_paired"] = round(
                statistics.median(r["physics" + clock] / r["no_physics" + clock] for r in rs), 3
            )
        summary[name] = row
    base = summary["baseline"]
    for name in names[1:]:
        for key in (
            "physics_median_us",
            "no_physics_median_us",
            "physics_cpu_median_us",
            "no_physics_cpu_median_us",
        ):
            summary[name][f"{key.removesuffix('_median_us')}_vs_baseline"] = round(
                summary[name][key] / base[key], 3
            )
    results: dict[str, Any] = {
        "machine": machine(),
        "baseline": str(baseline),
        "compiled": compiled_modules(),
        "pairs": pairs,
        "steps_per_round": steps,
        "rounds_per_worker": rounds,
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in load_after],
        "runs": runs,
        "summary": summary,
    }
    m = results["machine"]
    lines = [
        "# Logic benchmark: this checkout against a baseline checkout, interleaved\n",
        f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; each worker pinned to one core. "
        f"Baseline: {label or f'`{baseline}`'}. Per worker: {steps} steps of {entities} entities, n=4, {rounds} timed rounds "
        f"(physics on and off alternating); {pairs} workers per variant in rotating order. Load average "
        f"{load_before[0]:.2f} before, {load_after[0]:.2f} after (1 min).\n",
        "| variant | clock | with physics, median µs | without, median µs | physics ratio | ratio, paired | "
        "with physics vs baseline | without vs baseline |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, row in summary.items():
        for clock, label in (("", "wall"), ("_cpu", "CPU")):
            lines.append(
                f"| {name} | {label} | {row[f'physics{clock}_median_us']} | {row[f'no_physics{clock}_median_us']} | "
                f"{row[f'physics_ratio{clock}']} | {row[f'physics_ratio{clock}_paired']} | "
                f"{row.get(f'physics{clock}_vs_baseline', 1.0)} | {row.get(f'no_physics{clock}_vs_baseline', 1.0)} |"
            )
    this = summary["this (compiled)"]
    lines.append(
        "\nThis checkout's step with the physics against the baseline's own step (its physics, if it has any): "
        f"{this['physics_vs_baseline']}x wall, {this['physics_cpu_vs_baseline']}x CPU. Within this checkout, "
        f"the physics costs {this['physics_ratio_paired']}x the step without it (paired)."
    )
    write(out_dir, results_name, results, "\n".join(lines) + "\n")
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.logic")
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("compare", help="this checkout against a baseline checkout, interleaved")
    which = c.add_mutually_exclusive_group(required=True)
    which.add_argument("--baseline", type=Path, help="a checkout of the code to compare against")
    which.add_argument(
        "--baseline-rev",
        help="a revision of this repository to compare against (checked out and compiled in a temporary folder), "
        "e.g. 1bbf4a7^ for the logic before issue #13's physics",
    )
    c.add_argument("--pairs", type=int, default=6)
    c.add_argument("--steps", type=int, default=300)
    c.add_argument("--rounds", type=int, default=4)
    c.add_argument("--out", type=Path, default=ROOT / "bench" / "results")
    c.add_argument("--name", default="logic_compare", help="results file name (default logic_compare)")
    args = parser.parse_args(argv)
    if args.baseline_rev is not None:
        with checkout(args.baseline_rev) as tree:
            revision = subprocess.run(
                ["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
            ).stdout.strip()
            results = compare(
                args.out,
                tree,
                pairs=args.pairs,
                steps=args.steps,
                rounds=args.rounds,
                results_name=args.name,
                label=f"revision `{args.baseline_rev}` ({revision})",
            )
    else:
        results = compare(
            args.out,
            args.baseline,
            pairs=args.pairs,
            steps=args.steps,
            rounds=args.rounds,
            results_name=args.name,
        )
    print(json.dumps(results["summary"], indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
