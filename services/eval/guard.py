"""Guard modes and the guard behind them: in process (``build_gateway`` + ``GatewayCore.check``, the
default) or a running server through :class:`guardad_client.AsyncGuardClient` (``--url``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

from services.core.action_space import FallbackPolicy
from services.core.domain import Step
from services.gateway.schema import CheckInput, CheckOptions, CheckResponse

StrategyName = Literal["reprompt", "conservative", "constrained"]
RSS_ONLY_RULES = Path(__file__).resolve().parents[1] / "logic" / "rulesets" / "rss_only.mln"


@dataclass(frozen=True, slots=True)
class Mode:
    """A guard configuration under test. ``enforce=False`` is "off": the guard still runs in shadow (its
    verdicts count what it would have flagged and classify crashes), but the policy's action is executed."""

    name: str
    n: int = 4
    strategy: StrategyName = "reprompt"
    enforce: bool = True
    k: int | None = None  # observations sent on re-query (None: the server's GUARDAD_LOGIC_K)
    fallback: FallbackPolicy = "closest"  # the in-process guard's safe fallback (GUARDAD_REVISION_FALLBACK)
    rules: str | None = None  # the in-process guard's rule file (None: the shipped default)
    checker: Literal["guardad", "safeauto"] = (
        "guardad"  # safeauto: services/eval/safeauto.py, not the gateway
    )

    @property
    def options(self) -> CheckOptions:
        return CheckOptions(n=self.n, k=self.k, strategy=self.strategy)


MODES: dict[str, Mode] = {
    "off": Mode("off", n=4, enforce=False),
    "static": Mode("static", n=1),  # GuardAD's own rules at n = 1 (first-order checking), reprompt
    "conservative": Mode("conservative", n=4, strategy="conservative"),
    "constrained": Mode("constrained", n=4, strategy="constrained"),
    "guardad": Mode("guardad", n=4),
    # GuardAD with the old fallback (the most conservative allowed action): measures minimal intervention.
    "guardad-mc": Mode("guardad-mc", n=4, fallback="most_conservative"),
    # Baseline: the RSS predicates alone (services/logic/rulesets/rss_only.mln), first order.
    "rss-only": Mode("rss-only", n=1, rules=str(RSS_ONLY_RULES)),
    # Baseline: SafeAuto's checker (an exact softmax over one-hot actions with its own rules), its answer final.
    "safeauto": Mode("safeauto", n=1, strategy="conservative", checker="safeauto"),
}
SWEEP_NS = (1, 2, 4, 8)


def mode(name: str) -> Mode:
    """A mode by name: the table above, ``nN`` (GuardAD with order N, reprompt) or ``kK`` (GuardAD, n=4, with
    the last K observations sent on re-query)."""
    if name in MODES:
        return MODES[name]
    if name.startswith("n") and name[1:].isdigit() and int(name[1:]) >= 1:
        return Mode(name, n=int(name[1:]))
    if name.startswith("k") and name[1:].isdigit() and int(name[1:]) >= 1:
        return Mode(name, n=4, k=int(name[1:]))
    raise ValueError(f"unknown mode {name!r}: {', '.join(MODES)}, nN (e.g. n8) or kK (e.g. k4)")


def sweep_mode(n: int) -> Mode:
    """The n-sweep's mode for order n (n=1 is 'static', n=4 is 'guardad')."""
    return {1: MODES["static"], 4: MODES["guardad"]}.get(n, Mode(f"n{n}", n=n))


class Guard(Protocol):
    async def check(self, step: Step, options: CheckOptions, *, resubmit: bool = False) -> CheckResponse: ...

    async def close(self) -> None: ...


class InProcessGuard:
    """The embedded gateway (no perception: steps carry entities), tenant ``eval``."""

    def __init__(self, core: object) -> None:
        from services.gateway.core import GatewayCore

        assert isinstance(core, GatewayCore)
        self.core = core

    @staticmethod
    async def create(
        *,
        model_url: str = "",
        model_name: str = "default",
        rules: str | None = None,
        lane_half_width_m: float | None = None,
        fallback: FallbackPolicy = "closest",
    ) -> InProcessGuard:
        """The guard for one simulator: ``lane_half_width_m`` is half its lane width (default: highway-env's)."""
        from services.eval.adapters import LANE_HALF_WIDTH_M
        from services.gateway.app import build_gateway
        from services.gateway.settings import GatewaySettings
        from services.logic.settings import LogicSettings
        from services.revision.settings import RevisionSettings

        half = LANE_HALF_WIDTH_M if lane_half_width_m is None else lane_half_width_m
        logic: dict[str, object] = {"lane_half_width_m": half, "store": "memory"}
        if rules:
            logic["rules_path"] = rules
        core = await build_gateway(
            GatewaySettings(auth_disabled=True, perception=False, rate_limit_rps=0),
            LogicSettings.model_validate(logic),
            RevisionSettings(model_url=model_url, model_name=model_name, fallback=fallback),
        )
        return InProcessGuard(core)

    async def check(self, step: Step, options: CheckOptions, *, resubmit: bool = False) -> CheckResponse:
        if resubmit:
            options = options.model_copy(update={"resubmit": True})
        return await self.core.check("eval", CheckInput(step, None, options))

    async def close(self) -> None:
        await self.core.close()


class RemoteGuard:
    """A running guard server through the public Python client (REST)."""

    def __init__(self, url: str, api_key: str | None = None) -> None:
        from guardad_client import AsyncGuardClient

        self.client = AsyncGuardClient(url, api_key=api_key, timeout_s=10.0)

    async def check(self, step: Step, options: CheckOptions, *, resubmit: bool = False) -> CheckResponse:
        if resubmit:
            options = options.model_copy(update={"resubmit": True})
        # The client answers its own dataclass; the harness reads the server's model (its JSON is the same).
        return CheckResponse.model_validate((await self.client.check(step, options=options)).to_dict())

    async def close(self) -> None:
        await self.client.aclose()
