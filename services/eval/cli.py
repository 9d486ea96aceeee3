"""``guardad eval``: closed-loop runs of policies under guard modes, a Markdown table and PNG plots.

guardad eval --suite standard --out results/eval --workers 2
guardad eval --env highway-fast-v0 --policy expert:0.1 --mode off --mode guardad --seeds 10
guardad eval --env sumo-junction --mode off --mode guardad --seeds 30         # the SUMO junction tier
guardad eval --policy llm --llm-local --mode off --mode guardad --seeds 2     # slow: a real LLM per step
guardad eval --url http://127.0.0.1:8080 ...                                  # a running guard server

Modes: off, static (n=1), conservative, constrained, guardad (n=4, reprompt), nN (order N), kK (GuardAD with
the last K observations sent on re-query; only an LLM endpoint reads them).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

from services.eval.guard import MODES, SWEEP_NS, mode, sweep_mode
from services.eval.metrics import summarize
from services.eval.report import write
from services.eval.runner import Episode, Job, run_jobs, stderr_progress
from services.eval.sumo import ENV_NAME as SUMO_ENV
from services.eval.sumo import SumoEpisode

NOISY_MODES = ("off", "static", "conservative", "constrained", "guardad") + tuple(
    sweep_mode(n).name for n in SWEEP_NS if sweep_mode(n).name not in MODES
)


SUMO_SEEDS = 30
SUMO_MODES = ("off", "static", "guardad")


def standard_suite(seeds: int = 50, seed_start: int = 0) -> list[tuple[str, str, str, int]]:
    """(env, policy, mode, seeds) of ``make eval``: highway-fast-v0 with the noisy expert (p=0.1) in every
    mode and the n-sweep, the safe expert (p=0) off and guarded (minimal intervention), always-accelerate and
    random off/static/guardad (20 seeds); intersection-v0 (duration 20) with the noisy expert in every mode;
    the SUMO junction tier (30 seeds) with the noisy expert off/static/guardad and the safe expert off/guardad."""
    suite = [("highway-fast-v0", "expert:0.1", m, seeds) for m in NOISY_MODES]
    suite += [("highway-fast-v0", "expert:0", m, seeds) for m in ("off", "guardad")]
    suite += [
        ("highway-fast-v0", p, m, min(seeds, 20))
        for p in ("accelerate", "random")
        for m in ("off", "static", "guardad")
    ]
    suite += [("intersection-v0", "expert:0.1", m, seeds) for m in NOISY_MODES]
    suite += [(SUMO_ENV, "expert:0.1", m, min(seeds, SUMO_SEEDS)) for m in SUMO_MODES]
    suite += [(SUMO_ENV, "expert:0", m, min(seeds, SUMO_SEEDS)) for m in ("off", "guardad")]
    return suite


def smoke_suite() -> list[tuple[str, str, str, int]]:
    """Two episodes of every mode with a very noisy expert (p=0.3) on highway-fast-v0."""
    return [
        ("highway-fast-v0", "expert:0.3", m, 2)
        for m in ("off", "static", "conservative", "constrained", "guardad")
    ]


def _jobs(
    plan: Sequence[tuple[str, str, str, int]], args: argparse.Namespace, llm_url: str | None
) -> list[Job]:
    jobs = []
    for env, policy, m, n in plan:
        mode(m)  # validate early
        if env == SUMO_ENV:
            continue  # run by run_sumo
        seeds = list(range(args.seed_start, args.seed_start + n))
        for i in range(0, len(seeds), args.chunk):
            jobs.append(
                Job(
                    env,
                    policy,
                    m,
                    tuple(seeds[i : i + args.chunk]),
                    url=args.url,
                    llm_url=llm_url,
                    llm_model=args.llm_model,
                    rules=str(args.rules) if args.rules else None,
                    duration=args.duration,
                )
            )
    return jobs


def _sumo_noise(policy: str) -> float:
    name, _, arg = policy.partition(":")
    if name != "expert":
        raise ValueError(f"the SUMO tier drives its own rule expert: expert[:P], not {policy!r}")
    return float(arg) if arg else 0.1


def run_sumo(
    plan: Sequence[tuple[str, str, str, int]], args: argparse.Namespace, *, quiet: bool
) -> list[SumoEpisode]:
    """The plan's SUMO entries (in this process: libsumo is one simulation per process), grouped by noise."""
    import asyncio

    from services.eval.sumo import run_suite

    groups: dict[tuple[float, int], list[str]] = {}
    for env, policy, m, n in plan:
        if env == SUMO_ENV:
            groups.setdefault((_sumo_noise(policy), n), []).append(m)
    out: list[SumoEpisode] = []
    for (p, n), modes in groups.items():
        seeds = range(args.seed_start, args.seed_start + n)
        out += asyncio.run(
            run_suite(modes, seeds, p=p, url=args.url, progress=None if quiet else stderr_progress)
        )
    return out


def _guard_note(url: str | None, llm_url: str | None, plan: Sequence[tuple[str, str, str, int]]) -> str:
    if url:
        return f"at {url}"
    if llm_url and any(p == "llm" for _, p, _, _ in plan):
        return "in process (build_gateway); reprompt re-queries the LLM driver's model through the revision service"
    return "in process (build_gateway, no model endpoint: reprompt re-queries the policy caller-side)"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="guardad eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--suite", choices=["standard", "smoke"], help="a predefined plan (overrides env/policy/mode)"
    )
    p.add_argument(
        "--env",
        action="append",
        help=f"highway-env id, or {SUMO_ENV} (the SUMO tier) (repeatable; default highway-fast-v0)",
    )
    p.add_argument(
        "--policy",
        action="append",
        help="expert[:P], accelerate, random, llm (repeatable; default expert:0.1)",
    )
    p.add_argument(
        "--mode",
        action="append",
        help=f"{', '.join(MODES)}, or nN (repeatable; default all of {', '.join(NOISY_MODES)})",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=50,
        help="episodes per (env, policy, mode), seeds seed-start.. (default 50)",
    )
    p.add_argument("--seed-start", type=int, default=0)
    p.add_argument("--duration", type=int, help="episode length in seconds (default: the environment's)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes (default 2)")
    p.add_argument("--chunk", type=int, default=10, help="seeds per job (the unit of parallel work)")
    p.add_argument("--url", help="a running guard server (REST) instead of the in-process gateway")
    p.add_argument(
        "--rules", type=Path, help="rule file for the in-process guard (default: the shipped rules)"
    )
    p.add_argument(
        "--llm-url", help="OpenAI-compatible base URL of the LLM driver (and the re-queried model)"
    )
    p.add_argument(
        "--llm-local", action="store_true", help="start the local SmolLM2 llama-server for the LLM driver"
    )
    p.add_argument("--llm-model", default="default")
    p.add_argument(
        "--out", type=Path, default=Path("results/eval"), help="results folder (default results/eval)"
    )
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    if args.seeds < 1 or args.chunk < 1:
        print("guardad eval: --seeds and --chunk must be positive", file=sys.stderr)
        return 2
    if args.suite == "standard":
        plan = standard_suite(args.seeds, args.seed_start)
    elif args.suite == "smoke":
        plan = smoke_suite()
    else:
        envs = args.env or ["highway-fast-v0"]
        policies = args.policy or ["expert:0.1"]
        modes = args.mode or list(NOISY_MODES)
        if "off" not in modes:
            modes = ["off", *modes]  # the paired baseline
        plan = [(e, p, m, args.seeds) for e in envs for p in policies for m in modes]
    with ExitStack() as stack:
        llm_url = args.llm_url
        if args.llm_local and not llm_url:
            from services.revision.llm_server import LlamaServer

            llm_url = stack.enter_context(LlamaServer()).base_url
        if any(p == "llm" for _, p, _, _ in plan) and not llm_url:
            print("guardad eval: the llm policy needs --llm-url or --llm-local", file=sys.stderr)
            return 2
        try:
            jobs = _jobs(plan, args, llm_url)
            for env, policy, _, _ in plan:
                if env == SUMO_ENV:
                    _sumo_noise(policy)
        except ValueError as exc:
            print(f"guardad eval: {exc}", file=sys.stderr)
            return 2
        workers = 1 if llm_url else args.workers  # one LLM server slot: no point in parallel episodes
        started = time.perf_counter()
        episodes: list[Episode] = run_jobs(
            jobs, workers=workers, progress=None if args.quiet else stderr_progress
        )
        sumo_episodes = run_sumo(plan, args, quiet=args.quiet)
        episodes += [e.episode for e in sumo_episodes]
        elapsed = time.perf_counter() - started
    summaries = summarize(episodes)
    notes = (
        f"{len(episodes)} episodes in {elapsed:.0f} s ({workers} worker(s) for highway-env"
        f"{', the SUMO tier in the main process' if sumo_episodes else ''}); guard "
        f"{_guard_note(args.url, llm_url, plan)}."
    )
    for path in write(args.out, summaries, episodes, notes=notes, with_plots=not args.no_plots):
        print(path)
    if sumo_episodes:
        from services.eval.sumo import report

        text, _ = report(sumo_episodes, notes=notes)
        path = args.out / "sumo.md"
        path.write_text(text, encoding="utf-8")
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
