"""``guardad eval``: closed-loop runs of policies under guard modes, a Markdown table and PNG plots.

guardad eval --suite standard --out results/eval --workers 2                 # make eval
guardad eval --suite full --out results/eval-full --workers 2                # make eval-full: the matrix
guardad eval --suite heldout-like --seeds 20 --mode guardad --out results/eval/heldout
guardad eval --suite full --env merge-v0 --seeds 10                          # one environment of the matrix
guardad eval --suite noise --out results/eval/noise --workers 2                # make eval-noise: n under noise
guardad eval --env highway-dense+miss20 --mode static --mode guardad          # the guard sees perception noise
guardad eval --env highway-dense --policy expert:0.1 --mode off --mode guardad --seeds 10
guardad eval --env sumo-junction --mode off --mode guardad --seeds 30         # the SUMO junction tier
guardad eval --policy llm --llm-local --mode off --mode guardad --seeds 2     # slow: a real LLM per step
guardad eval --url http://127.0.0.1:8080 ...                                  # a running guard server

Environments: the variants of the matrix (highway-fast-v0, highway-dense, highway-very-dense,
highway-aggressive, highway-2lane, highway-4lane, merge-v0, roundabout-v0, roundabout-nopath, intersection-v0,
intersection-nopath, highway-v0) and sumo-junction; ``ENV+LEVEL`` (e.g. highway-dense+miss20) has the guard see
the perception-noise level LEVEL of services/eval/noise.py (none, mild, miss20, miss20burst, degraded; positions and positions-noyaw: no velocities, with and without ego.yaw_rate). Modes: off, static (n=1), conservative, constrained,
guardad (n=4, reprompt), guardad-mc (GuardAD with the old most-conservative fallback), rss-only (the RSS
predicates alone, n=1), safeauto (SafeAuto's checker: an exact softmax over one-hot actions, services/eval/safeauto.py), nN (order N), kK (GuardAD with the last K observations sent on re-query; only an LLM
endpoint reads them). With --suite, --env and --policy pick cells of the suite and --mode replaces its modes;
--seeds replaces its seed count.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path

from services.eval.adapters import ENV_VARIANTS
from services.eval.guard import MODES, mode
from services.eval.metrics import summarize
from services.eval.noise import split_noise
from services.eval.report import write
from services.eval.runner import Episode, Job, ProgressBar, run_jobs
from services.eval.suites import NOISY_MODES, SUITES, Plan, plan, standard_suite, suite
from services.eval.sumo import ENV_NAME as SUMO_ENV
from services.eval.sumo import SumoEpisode

__all__ = ["SUMO_ENV", "main", "parser", "standard_suite"]


def _jobs(rows: Plan, args: argparse.Namespace, llm_url: str | None) -> list[Job]:
    jobs = []
    for env, policy, m, n in rows:
        mode(m)  # validate early
        if env == SUMO_ENV:
            continue  # run by run_sumo
        if split_noise(env)[0] not in ENV_VARIANTS:
            raise ValueError(f"unknown environment {env!r}: {', '.join([*ENV_VARIANTS, SUMO_ENV])}")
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


def run_sumo(rows: Plan, args: argparse.Namespace, *, quiet: bool) -> list[SumoEpisode]:
    """The plan's SUMO entries (in this process: libsumo is one simulation per process), grouped by noise."""
    import asyncio

    from services.eval.sumo import run_suite

    groups: dict[tuple[float, int], list[str]] = {}
    for env, policy, m, n in rows:
        if env == SUMO_ENV:
            groups.setdefault((_sumo_noise(policy), n), []).append(m)
    out: list[SumoEpisode] = []
    for (p, n), modes in groups.items():
        seeds = range(args.seed_start, args.seed_start + n)
        out += asyncio.run(
            run_suite(modes, seeds, p=p, url=args.url, progress=None if quiet else ProgressBar("SUMO"))
        )
    return out


def _guard_note(url: str | None, llm_url: str | None, rows: Plan) -> str:
    if url:
        return f"at {url}"
    if llm_url and any(p == "llm" for _, p, _, _ in rows):
        return "in process (build_gateway); reprompt re-queries the LLM driver's model through the revision service"
    return "in process (build_gateway, no model endpoint: reprompt re-queries the policy caller-side)"


def _version(distribution: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(distribution)
    except PackageNotFoundError:
        return "(not installed)"


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="guardad eval", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--suite",
        choices=list(SUITES),
        help="a predefined plan: standard (make eval), full (the matrix, make eval-full), heldout-like (what "
        "issue #13's targets measure), smoke; ncap / false-reaction / protocols: the Euro NCAP and UN R152 "
        "protocols (services/eval/protocols, make eval-ncap)",
    )
    p.add_argument(
        "--env",
        action="append",
        help=f"environment variant ({', '.join(ENV_VARIANTS)}) or {SUMO_ENV} (the SUMO tier) (repeatable; "
        "default highway-fast-v0; with --suite: only these of the suite's)",
    )
    p.add_argument(
        "--policy",
        action="append",
        help="expert[:P], accelerate, random, llm (repeatable; default expert:0.1; with --suite: only these of "
        "the suite's)",
    )
    p.add_argument(
        "--mode",
        action="append",
        help=f"{', '.join(MODES)}, or nN (repeatable; default all of {', '.join(NOISY_MODES)}; with --suite: "
        "instead of the suite's modes; off always runs)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        help="episodes per (env, policy, mode), seeds seed-start.. (default 50; with --suite: the suite's)",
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


def _plan(args: argparse.Namespace) -> Plan:
    if args.suite:
        return plan(suite(args.suite, args.seeds, envs=args.env, policies=args.policy, modes=args.mode))
    envs = args.env or ["highway-fast-v0"]
    policies = args.policy or ["expert:0.1"]
    modes = args.mode or list(NOISY_MODES)
    if "off" not in modes:
        modes = ["off", *modes]  # the paired baseline
    seeds = 50 if args.seeds is None else args.seeds
    return [(e, p, m, seeds) for e in envs for p in policies for m in modes]


PROTOCOL_SUITES = ("ncap", "false-reaction", "protocols")


def _protocol_suite(argv: Sequence[str]) -> bool:
    """Whether the command asks for the Euro NCAP / UN R152 protocols (services/eval/protocols)."""
    named = {a.split("=", 1)[1] for a in argv if a.startswith("--suite=")}
    named |= {b for a, b in zip(argv, argv[1:], strict=False) if a == "--suite"}
    return bool(named & set(PROTOCOL_SUITES))


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if _protocol_suite(args_list):
        from services.eval.protocols.cli import main as protocols_main

        return protocols_main(args_list)
    args = parser().parse_args(args_list)
    os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
    if (args.seeds is not None and args.seeds < 1) or args.chunk < 1:
        print("guardad eval: --seeds and --chunk must be positive", file=sys.stderr)
        return 2
    try:
        rows = _plan(args)
    except ValueError as exc:
        print(f"guardad eval: {exc}", file=sys.stderr)
        return 2
    if not rows:
        print("guardad eval: nothing to run (no cell of the suite matches --env/--policy)", file=sys.stderr)
        return 2
    with ExitStack() as stack:
        llm_url = args.llm_url
        if args.llm_local and not llm_url:
            from services.revision.llm_server import LlamaServer

            llm_url = stack.enter_context(LlamaServer()).base_url
        if any(p == "llm" for _, p, _, _ in rows) and not llm_url:
            print("guardad eval: the llm policy needs --llm-url or --llm-local", file=sys.stderr)
            return 2
        try:
            jobs = _jobs(rows, args, llm_url)
            for env, policy, _, _ in rows:
                if env == SUMO_ENV:
                    _sumo_noise(policy)
        except ValueError as exc:
            print(f"guardad eval: {exc}", file=sys.stderr)
            return 2
        workers = 1 if llm_url else args.workers  # one LLM server slot: no point in parallel episodes
        started = time.perf_counter()
        episodes: list[Episode] = run_jobs(
            jobs, workers=workers, progress=None if args.quiet or not jobs else ProgressBar("highway-env")
        )
        sumo_episodes = run_sumo(rows, args, quiet=args.quiet)
        episodes += [e.episode for e in sumo_episodes]
        elapsed = time.perf_counter() - started
    summaries = summarize(episodes)
    notes = (
        f"{f'Suite {args.suite}: ' if args.suite else ''}{len(episodes)} episodes in {elapsed:.0f} s "
        f"({workers} worker(s) for highway-env{', the SUMO tier in the main process' if sumo_episodes else ''}); "
        f"guard {_guard_note(args.url, llm_url, rows)}; highway-env {_version('highway-env')}."
        + (f" Episodes cut at {args.duration} s." if args.duration else "")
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
