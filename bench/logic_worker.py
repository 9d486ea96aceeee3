"""One timing run of the logic step, for ``python -m bench.logic compare``: run as a script with PYTHONPATH set to
the checkout to time (this file imports nothing of bench/, so an older checkout can be timed with it).

Reads the steps (JSON lines) from ``argv[1]``; times ``SafetyLogic.assess`` at n=4 with and without the physics,
the two alternating round by round (the first round of each warms the caches and is not counted); prints the
median of each in µs as JSON, wall time and the thread's CPU time (steadier on a shared machine). ``--pure`` runs the pure-Python source of the compiled modules.
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time


def main() -> None:
    path, rounds = sys.argv[1], int(sys.argv[2])
    if "--pure" in sys.argv:
        from services.logic.native import use_pure_python

        use_pure_python()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    from services.core.domain import Step
    from services.logic.engine import SafetyLogic
    from services.logic.settings import LogicSettings

    with open(path, "rb") as f:
        steps = [Step.model_validate_json(line) for line in f if line.strip()]
    logics = {
        "physics": SafetyLogic.from_settings(LogicSettings(order=4)),
        "no_physics": SafetyLogic.from_settings(LogicSettings(order=4, physics=False)),
    }
    histories: dict[str, list] = {name: [] for name in logics}  # type: ignore[type-arg]
    samples: dict[str, list[int]] = {name: [] for name in logics}
    cpu: dict[str, list[int]] = {name: [] for name in logics}
    keep = 3
    for r in range(rounds + 1):
        order = list(logics) if r % 2 == 0 else list(reversed(logics))
        for name in order:
            logic, history = logics[name], histories[name]
            for step in steps:
                c0 = time.thread_time_ns()
                t0 = time.perf_counter_ns()
                assessment = logic.assess(step, history)
                elapsed = time.perf_counter_ns() - t0
                used = time.thread_time_ns() - c0
                if r > 0:
                    samples[name].append(elapsed)
                    cpu[name].append(used)
                history.append(assessment.record)
                if len(history) > keep:
                    del history[0]
    medians = {name: statistics.median(s) / 1000.0 for name, s in samples.items()}
    medians.update({f"{name}_cpu": statistics.median(s) / 1000.0 for name, s in cpu.items()})
    print(json.dumps(medians))


if __name__ == "__main__":
    main()
