"""Settings of the logic (safety-state) service. Environment prefix ``GUARDAD_LOGIC_``."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

DEFAULT_RULES = Path(__file__).parent / "rulesets" / "default.mln"

PredicateSubset = Literal["all", "ego_static", "participants"]
StoreKind = Literal["memory", "redis"]


class LogicSettings(BaseSettings):
    """How predicates are grounded, how far the logic looks back, and when a constraint counts as active."""

    model_config = SettingsConfigDict(
        env_prefix="GUARDAD_LOGIC_",
        extra="ignore",
        frozen=True,
        use_attribute_docstrings=True,
        populate_by_name=True,
    )

    rules_path: Path = DEFAULT_RULES
    """Rule file (.mln syntax) to load; the shipped default covers lights, signs, VRUs, TTC, cut-ins, lanes."""

    max_rules_bytes: int = Field(default=1_048_576, ge=1)
    """Largest rule file accepted, in bytes."""

    max_formulas: int = Field(default=10_000, ge=1)
    """Most formulas a rule file may hold."""

    order: int = Field(default=4, ge=1, le=64, alias="GUARDAD_LOGIC_N")
    """n, the order of the Markov logic: steps the logic sees, the current one included (1 = first-order)."""

    observations: int = Field(default=2, ge=1, le=64, alias="GUARDAD_LOGIC_K")
    """k, how many recent observations are kept for re-querying the model (the window keeps max(n, k))."""

    activation_threshold: float = Field(default=0.5, gt=0.0, le=1.0)
    """A constraint is active when its marginal reaches this (soft constraints may declare their own)."""

    predicate_subset: PredicateSubset = "all"
    """Ablation: 'all', 'ego_static' (environment and ego predicates only) or 'participants' (targets only)."""

    lane_half_width_m: float = Field(default=1.75, gt=0.0)
    """Half the ego lane's width; lateral offsets beyond it are left/right regions."""

    front_offset_m: float = Field(default=2.5, ge=0.0)
    """Entities further ahead than this (x, metres) are in a front region; closer ones are alongside."""

    alongside_rear_m: float = Field(default=10.0, ge=0.0)
    """Entities alongside (left/right) reach back this far behind the ego; further back is 'rear'."""

    near_distance_m: float = Field(default=10.0, gt=0.0)
    """Distance under which the Near cue holds."""

    motion_threshold_mps: float = Field(default=0.5, gt=0.0)
    """Range rate (m/s) beyond which an entity is approaching or moving away."""

    lateral_threshold_mps: float = Field(default=0.3, gt=0.0)
    """Lateral speed (m/s) beyond which an entity is crossing or cutting in."""

    static_threshold_mps: float = Field(default=0.5, gt=0.0)
    """Ground speed (m/s) under which an entity is static (needs the ego speed)."""

    ttc_threshold_s: float = Field(default=3.0, gt=0.0)
    """Time-to-collision under which the Closing_Fast cue holds."""

    ego_stopped_mps: float = Field(default=0.5, ge=0.0)
    """Ego speed under which Ego_Stopped holds."""

    ego_fast_mps: float = Field(default=15.0, gt=0.0)
    """Ego speed over which Ego_Fast holds."""

    max_entities: int = Field(default=256, ge=1)
    """Most entities one step may carry."""

    max_component_atoms: int = Field(default=14, ge=1, le=20)
    """Largest group of coupled constraints inferred exactly (2^size assignments are enumerated)."""

    session_ttl_s: float = Field(default=600.0, gt=0.0)
    """Idle time after which a session's window expires."""

    store: StoreKind = "memory"
    """Where session windows live: 'memory' (one process, the embedded default) or 'redis' (shared)."""

    redis_url: str = "redis://127.0.0.1:6379/0"
    """Redis server for the 'redis' store."""

    redis_prefix: str = "guardad:"
    """Key prefix; keys are <prefix>{tenant:session}:window (a Redis Cluster hash tag per session)."""

    redis_timeout_s: float = Field(default=0.2, gt=0.0)
    """Bound on each Redis call; past it the step is decided degraded (no history, conservative). It also
    counts the wait for the event loop, so at saturation a tight bound turns queueing into degraded answers
    (steps then missing from their windows): a refused connection fails at once whatever the bound."""

    redis_max_connections: int = Field(default=256, ge=1)
    """Connection pool size per process; a step waits at most redis_timeout_s for a free connection."""

    memory_max_sessions: int = Field(default=100_000, ge=1)
    """Most sessions the memory store keeps (the least recently used is evicted)."""

    window_cache_sessions: int = Field(default=4096, ge=0)
    """Sessions whose window this process keeps decoded after writing it, so the next step of the session
    skips the store read (the append still checks atomically that no other writer came in between, and
    re-reads if one did). 0 disables it."""

    tracker_max_distance_m: float = Field(default=4.0, gt=0.0)
    """Tracker gate: how far (m, after prediction) an entity may be from a track to continue it."""

    tracker_max_missed_steps: int = Field(default=3, ge=0)
    """Steps a vanished track stays recoverable (and counts as recently seen)."""

    @property
    def window_length(self) -> int:
        return max(self.order, self.observations)
