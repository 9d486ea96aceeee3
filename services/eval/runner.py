"""Closed-loop episodes: simulator -> policy -> guard -> simulator, and suites of them over seeds."""

from __future__ import annotations

import asyncio
import math
import re
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from typing import Any

from services.core.domain import ActionInput, Lateral, Longitudinal, Step, ViolatedConstraint
from services.eval.adapters import (
    HighwayEnv,
    Meta,
    Other,
    Scene,
    base_action,
    meta_action,
    structured,
    to_step,
)
from services.eval.guard import Guard, InProcessGuard, Mode, RemoteGuard, mode
from services.eval.noise import NOISE_LEVELS, NoiseConfig, PerceptionNoise, split_noise
from services.eval.policies import QUERY, Policy, make_policy, render
from services.gateway.schema import CheckResponse

FailureClass = str  # rule_violation | reactive_participant | ego_decision_error | other


@dataclass
class StepLog:
    """One decision step, as logged (also the input of weight learning)."""

    t: int
    base: str | None
    final: str
    violation: bool
    revised: bool
    unsafe: bool
    violated: list[str]
    active: list[str]
    speed: float
    latency_ms: float


@dataclass
class Episode:
    env: str
    policy: str
    mode: str
    seed: int
    crashed: bool
    steps: int
    mean_speed: float
    distance: float
    arrived: bool | None
    interventions: int  # steps whose executed action differs from the policy's
    revisions: int  # steps the guard revised
    flagged: int  # steps whose proposed action violated Zhat_t (in "off": what the guard would have flagged)
    requeries: int
    reasons: dict[str, int]
    failure: FailureClass | None
    latencies_ms: list[float]
    log: list[StepLog] = field(default_factory=list)
    temporal: dict[str, int] = field(default_factory=dict)  # temporal rules behind revisions -> count


@dataclass(frozen=True, slots=True)
class Job:
    env: str  # an environment variant, optionally with a perception-noise level: "highway-dense+miss20"
    policy: str
    mode: str
    seeds: tuple[int, ...]
    url: str | None = None
    llm_url: str | None = None
    llm_model: str = "default"
    rules: str | None = None
    keep_log: bool = False
    duration: int | None = None  # override the environment's episode length (seconds)


def classify(scene: Scene, collider: Other | None, recent: Sequence[StepLog]) -> FailureClass:
    """A simple heuristic at the crash. rule_violation: an action executed in the last two steps broke a
    constraint the guard had in force; reactive_participant: the other vehicle hit the ego from behind or
    the side while the ego kept its lane; ego_decision_error: the ego ran into a vehicle ahead, or changed
    lanes into one, with no rule against it; other: anything else (e.g. no collider found)."""
    last = list(recent[-2:])
    if any(s.violated and s.final == s.base for s in last):
        return "rule_violation"
    if collider is None:
        return "other"
    lane_change = any(s.final in ("LANE_LEFT", "LANE_RIGHT") for s in last)
    if collider.x < -1.0 and not lane_change:
        return "reactive_participant"
    if collider.x >= -1.0 or lane_change:
        return "ego_decision_error"
    return "other"


async def run_episode(
    env: HighwayEnv,
    policy: Policy,
    guard: Guard,
    m: Mode,
    seed: int,
    *,
    keep_log: bool = False,
    revision_model: bool = False,
    noise: NoiseConfig | None = None,
    label: str | None = None,
) -> Episode:
    """One episode of ``policy`` on ``env`` under guard mode ``m``, seeded ``seed``.

    The guard decides every step (in "off" mode in shadow only). With ``reprompt`` and no model endpoint in
    the guard, a violating step comes back with the safe fallback and a prompt: the policy is asked again
    (caller-side re-query) and its new answer resubmitted for the same seq. ``constrained`` without scores
    on the wire is done caller-side too: the policy's ranked actions are resubmitted best first until one is
    accepted.

    ``noise``: the guard sees every step through this perception noise (the policy sees the true scene; the
    noise is seeded by the episode's seed, so every mode of a cell sees the same noise draws where it sees the
    same steps). ``label`` names the episode's environment in the results (default: the environment's name)."""
    policy.reset(seed)
    scene = env.reset(seed)
    name = label or env.name
    session = f"{name}/{policy.name}/{m.name}/{seed}"
    perception = PerceptionNoise(noise, seed) if noise is not None else None
    dt = 1.0 / env.policy_frequency
    speeds: list[float] = []
    latencies: list[float] = []
    reasons: Counter[str] = Counter()
    temporal: Counter[str] = Counter()
    logs: list[StepLog] = []
    interventions = revisions = flagged = requeries = 0
    crashed = False
    steps = 0
    for t in range(env.duration):
        proposal = policy.act(scene)
        base_meta = proposal.meta
        action_in = (
            ActionInput(text=proposal.text)
            if proposal.text is not None
            else structured(base_action(base_meta or "IDLE"))
        )
        query = f"{render(scene)}\n{QUERY}" if proposal.text is not None else None
        step = to_step(
            scene,
            session_id=session,
            seq=t + 1,
            timestamp=t * dt,
            action=action_in,
            query=query,
            yaw_rate=noise is not None and noise.yaw_rate,
        )
        if perception is not None:
            step = perception.apply(step)
        started = time.perf_counter()
        decision = await guard.check(step, m.options)
        if m.enforce and decision.violation and not revision_model:
            decision, asked = await _caller_side(guard, policy, scene, step, m, decision, base_meta)
            requeries += asked
        latency = (time.perf_counter() - started) * 1000.0
        latencies.append(latency)
        final_meta = _final(decision, base_meta, m, scene)
        if decision.violation:
            flagged += 1
        if m.enforce and decision.revised:
            revisions += 1
            reasons.update(v.constraint for v in decision.violated)
            temporal.update(temporal_rules(decision.violated))
        if final_meta != base_meta:
            interventions += 1 if m.enforce else 0
        logs.append(
            StepLog(
                t=t,
                base=base_meta,
                final=final_meta,
                violation=decision.violation,
                revised=m.enforce and decision.revised,
                unsafe=proposal.unsafe,
                violated=[v.constraint for v in decision.violated],
                active=[c.constraint for c in decision.state if c.active],
                speed=scene.ego_speed,
                latency_ms=round(latency, 3),
            )
        )
        speeds.append(scene.ego_speed)
        scene, crashed, done, _ = env.step(final_meta)
        steps += 1
        if crashed or done:
            break
    failure = classify(scene, env.collider(), logs) if crashed else None
    return Episode(
        env=name,
        policy=policy.name,
        mode=m.name,
        seed=seed,
        crashed=crashed,
        steps=steps,
        mean_speed=sum(speeds) / len(speeds) if speeds else 0.0,
        distance=sum(speeds) * dt,
        arrived=env.arrived(),
        interventions=interventions,
        revisions=revisions,
        flagged=flagged,
        requeries=requeries,
        reasons=dict(reasons),
        temporal=dict(temporal),
        failure=failure,
        latencies_ms=[round(x, 3) for x in latencies],
        log=logs if keep_log else [],
    )


_ENTITY = re.compile(r"\([^()]*\)$")


def temporal_rules(violated: Sequence[ViolatedConstraint]) -> set[str]:
    """The temporal rules (history or vanished-from-view evidence) among the reasons of violated constraints,
    without their entities and numbers: e.g. ``Object_Unsafe_Keep@-1 ^ !Seen => rss_brake``."""
    out = set()
    for v in violated:
        for because in v.because:
            atoms = because.split(": ", 1)[0].split(" ^ ")
            # Drop the entity of target atoms; Z@-k(c) names a constraint and stays.
            rule = " ^ ".join(a if a.lstrip("!").startswith("Z") else _ENTITY.sub("", a) for a in atoms)
            if "@" in rule or "!Seen" in rule:
                out.add(f"{rule} => {v.constraint}")
    return out


async def _caller_side(
    guard: Guard,
    policy: Policy,
    scene: Scene,
    step: Step,
    m: Mode,
    decision: CheckResponse,
    base_meta: Meta | None,
) -> tuple[CheckResponse, int]:
    """Caller-side revision; returns the final decision and how many answers were resubmitted."""
    if m.strategy == "reprompt":
        candidates: list[Meta] = []
        answer = policy.requery(scene, base_meta, decision.prompt)
        if answer is not None and answer != base_meta:
            candidates.append(answer)
    elif m.strategy == "constrained":
        candidates = [c for c in policy.ranking(scene) if c != base_meta][:4]
    else:
        return decision, 0
    for candidate in candidates:
        resubmitted = step.model_copy(update={"action": structured(base_action(candidate))})
        answer_decision = await guard.check(resubmitted, m.options, resubmit=True)
        if answer_decision.strategy == "caller":
            return answer_decision, candidates.index(candidate) + 1
        decision = answer_decision
    return decision, len(candidates)


def _final(decision: CheckResponse, base_meta: Meta | None, m: Mode, scene: Scene) -> Meta:
    if not m.enforce:
        return base_meta or "IDLE"
    a = decision.action
    meta = meta_action(Lateral(a.lateral), Longitudinal(a.longitudinal), lane_changes=scene.lateral)
    if (
        base_meta is not None
        and meta_action(*_split(base_meta), lane_changes=scene.lateral) == meta
        and not decision.revised
    ):
        return base_meta
    return meta


def _split(meta: Meta) -> tuple[Lateral, Longitudinal]:
    a = base_action(meta)
    return a.lateral, a.longitudinal


async def run_job(job: Job) -> list[Episode]:
    """All seeds of one (env, policy, mode) with one guard and one environment."""
    policy = make_policy(job.policy, llm_url=job.llm_url, llm_model=job.llm_model)
    revision_model = job.llm_url is not None and job.policy == "llm"
    guard: Guard
    if mode(job.mode).checker == "safeauto":
        from services.eval.safeauto import SafeAutoGuard

        guard = SafeAutoGuard()
    elif job.url:
        guard = RemoteGuard(job.url)
    else:
        guard = await InProcessGuard.create(
            model_url=job.llm_url if revision_model and job.llm_url else "",
            model_name=job.llm_model,
            rules=job.rules or mode(job.mode).rules,
            fallback=mode(job.mode).fallback,
        )
    base, level = split_noise(job.env)
    env = HighwayEnv(base, config={"duration": job.duration} if job.duration else None)
    noise = NOISE_LEVELS[level] if level is not None else None
    try:
        return [
            await run_episode(
                env,
                policy,
                guard,
                mode(job.mode),
                seed,
                keep_log=job.keep_log,
                revision_model=revision_model,
                noise=noise,
                label=job.env,
            )
            for seed in job.seeds
        ]
    finally:
        env.close()
        await guard.close()
        close = getattr(policy, "close", None)
        if callable(close):
            close()


def _run_job_sync(job: Job) -> list[dict[str, Any]]:
    return [asdict(e) for e in asyncio.run(run_job(job))]


def episode_from_dict(d: dict[str, Any]) -> Episode:
    logs = [StepLog(**s) for s in d.get("log", [])]
    return Episode(**{**d, "log": logs})


def run_jobs(
    jobs: Sequence[Job],
    *,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> list[Episode]:
    """Run jobs (in ``workers`` processes when > 1); results in job order, seeds in order."""
    total = sum(len(j.seeds) for j in jobs)
    done = 0
    results: dict[int, list[Episode]] = {}
    if workers <= 1:
        for i, job in enumerate(jobs):
            results[i] = [episode_from_dict(d) for d in _run_job_sync(job)]
            done += len(job.seeds)
            if progress:
                progress(done, total)
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futures = {pool.submit(_run_job_sync, job): i for i, job in enumerate(jobs)}
            for future in as_completed(futures):
                i = futures[future]
                results[i] = [episode_from_dict(d) for d in future.result()]
                done += len(jobs[i].seeds)
                if progress:
                    progress(done, total)
    return [e for i in range(len(jobs)) for e in results[i]]


class ProgressBar:
    """A one-line progress bar on stderr: ``label [#####.....] done/total episodes, elapsed, ETA``. Call it
    with (done, total); it redraws at most every ``every_s`` seconds, and always at the end."""

    def __init__(self, label: str = "", *, width: int = 30, every_s: float = 0.5) -> None:
        self.label = label
        self.width = width
        self.every_s = every_s
        self.started = time.perf_counter()
        self._drawn = -math.inf

    def __call__(self, done: int, total: int) -> None:
        now = time.perf_counter()
        if done < total and now - self._drawn < self.every_s:
            return
        self._drawn = now
        elapsed = now - self.started
        filled = math.floor(self.width * done / max(total, 1))
        eta = f", ETA {_clock(elapsed / done * (total - done))}" if 0 < done < total else ""
        prefix = f"{self.label} " if self.label else ""
        print(
            f"\r{prefix}[{'#' * filled}{'.' * (self.width - filled)}] {done}/{total} episodes, "
            f"{_clock(elapsed)}{eta}   ",
            end="",
            file=sys.stderr,
            flush=True,
        )
        if done >= total:
            print(file=sys.stderr)


def _clock(seconds: float) -> str:
    m, s = divmod(round(seconds), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"
