"""``make bench``: run every benchmark part and write results under bench/results (or the given folder).

Parts in ``BY_NAME_ONLY`` take too long for ``make bench`` and run when named: ``python -m bench scaleout``."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

PARTS = ["logic", "state", "perception", "revision", "gateway", "budget", "tls", "failover", "tracing"]
BY_NAME_ONLY = ["scaleout"]  # 1, 2 and 4 gateway processes on standalone Redis and a Cluster: 2.5-10 minutes


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m bench")
    parser.add_argument(
        "parts",
        nargs="*",
        default=PARTS,
        help=f"parts to run (default: {' '.join(PARTS)}; also by name: {' '.join(BY_NAME_ONLY)})",
    )
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    args = parser.parse_args()
    # Parts pin this process to one core for their timings; each part starts from the original affinity
    # (the gateway part spreads its server and driver processes over the cores).
    cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    for part in args.parts:
        if cores is not None:
            os.sched_setaffinity(0, cores)
        try:
            module = importlib.import_module(f"bench.{part}")
        except ModuleNotFoundError as exc:
            print(f"bench: skipping {part}: {exc}", file=sys.stderr)
            continue
        print(f"== {part}", flush=True)
        module.run(args.out)
        print((args.out / f"{part}.md").read_text(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
