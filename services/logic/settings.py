"""Settings of the logic (safety-state) service. Environment prefix ``GUARDAD_LOGIC_``."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, SecretStr, ValidationInfo, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from services.core.settings import comma_pairs
from services.logic.store.topology import RedisMode, RedisTopology

DEFAULT_RULES = Path(__file__).parent / "rulesets" / "default.mln"

PredicateSubset = Literal["all", "ego_static", "participants"]
PositionReference = Literal["centre", "nearest_point"]
StoreKind = Literal["memory", "redis"]

_MAX_TENANT = 256  # the longest tenant name (the logic service's REST paths take no longer)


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

    max_tenant_rule_sets: int = Field(default=64, ge=0, le=1024)
    """Most tenants GUARDAD_LOGIC_TENANT_RULES may name (each of their files is held to the rule file limits)."""

    # After max_tenant_rule_sets: its validator reads the limit.
    tenant_rules: Annotated[tuple[tuple[str, Path], ...], NoDecode] = ()
    """Rule sets of their own for some tenants, 'tenant1=/path/a.mln,tenant2=/path/b.mln' (the tenant an API
    key names, GUARDAD_GATEWAY_API_KEYS; 'default' with auth disabled). Each file is validated at start and
    reloaded with the default rule set (all of them before any is swapped in); a tenant not named here decides
    on GUARDAD_LOGIC_RULES_PATH. Paths may not contain commas."""

    order: int = Field(default=4, ge=1, le=64, alias="GUARDAD_LOGIC_N")
    """n, the order of the Markov logic: steps the logic sees, the current one included (1 = first-order)."""

    max_order: int = Field(default=8, ge=1, le=64, alias="GUARDAD_LOGIC_MAX_N")
    """The largest n a request may ask for (options.n); larger ones are answered 400. Windows keep
    max(n, max_n, k) steps, so a request's n is the number of steps it sees."""

    observations: int = Field(default=2, ge=1, le=64, alias="GUARDAD_LOGIC_K")
    """k, how many recent observations are kept for re-querying the model (the window keeps max(n, max_n, k))."""

    activation_threshold: float = Field(default=0.5, gt=0.0, le=1.0)
    """A constraint is active when its marginal reaches this (soft constraints may declare their own)."""

    physics: bool = True
    """Ground the physics cues (RSS distances, every action over the horizon); off is an ablation (and the
    logic benchmark's baseline): rules on them then never fire."""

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

    static_release_mps: float = Field(default=0.8, gt=0.0)
    """Hysteresis of the Static cue: a track that was static at the previous step stays static until its ground
    speed exceeds this (0.3 m/s of noise per axis on a parked car's velocity crosses 0.5 m/s one step in four
    and 0.8 m/s one in thirty-five; a pedestrian setting off at walking pace crosses it at once)."""

    lane_following_max_angle_deg: float = Field(default=45.0, ge=1.0, le=89.0)
    """A vehicle whose ground velocity is at more than this angle to the ego's path (at 45 degrees: moving more
    across the path than along it) is crossing traffic: judged at its predicted place on the path, which the
    ego must be able to stop short of, not by RSS's lateral distance and Definition 2, which are made for
    traffic moving along lanes. Lower it only where every turning road user is known to the path (at 30
    degrees a vehicle curving round a ring the guard has no path for is no longer kept at RSS's lateral
    distance, and the highway-env roundabout without ego.path crashed 4-5 in 10 instead of 0)."""

    ttc_threshold_s: float = Field(default=3.0, gt=0.0)
    """Time-to-collision under which the Closing_Fast cue holds."""

    ego_stopped_mps: float = Field(default=0.5, ge=0.0)
    """Ego speed under which Ego_Stopped holds."""

    ego_fast_mps: float = Field(default=15.0, gt=0.0)
    """Ego speed over which Ego_Fast holds."""

    # --- physics: RSS safe distances (Shalev-Shwartz et al. 2017) and the action model -----------------------
    rss_response_time_s: float = Field(default=0.5, ge=0.0, le=5.0)
    """RSS ρ: the time before a proper response (braking) takes effect: compute, actuation delay, brake build-up."""

    rss_accel_max_mps2: float = Field(default=2.0, ge=0.0, le=10.0)
    """RSS a_max,accel: the most a car may accelerate during its response time."""

    rss_brake_min_mps2: float = Field(default=6.0, gt=0.0, le=15.0)
    """RSS a_min,brake: the braking a rear car is sure to achieve in its proper response; for the ego that is
    its 'stop' action (action_stop_mps2), so keep the two consistent."""

    rss_brake_max_mps2: float = Field(default=8.0, gt=0.0, le=15.0)
    """RSS a_max,brake: the hardest a front car may brake (about 0.8 g, emergency braking on a dry road)."""

    rss_brake_min_correct_mps2: float = Field(default=3.0, gt=0.0, le=15.0)
    """RSS a_min,brake,correct: the braking of a car in its correct lane facing oncoming traffic."""

    rss_lat_accel_max_mps2: float = Field(default=0.2, ge=0.0, le=10.0)
    """RSS a_lat,max,accel: the most lateral acceleration during the response time."""

    rss_lat_brake_min_mps2: float = Field(default=0.8, gt=0.0, le=10.0)
    """RSS a_lat,min,brake: the lateral braking of the proper lateral response."""

    rss_lat_margin_m: float = Field(default=0.3, ge=0.0, le=5.0)
    """RSS μ: the lateral fluctuation margin added to the safe lateral distance."""

    rss_min_gap_m: float = Field(default=1.0, ge=0.0, le=20.0)
    """Standstill distance added to every safe longitudinal distance, so a standing ego keeps a gap."""

    rss_release_margin_m: float = Field(default=1.0, ge=0.0, le=50.0)
    """Hysteresis: an action found unsafe for an entity stays unsafe until the gap clears the RSS minimum by
    this much plus rss_release_margin_s of the ego's speed, so answers do not flip while a gap hovers at the
    minimum."""

    rss_release_margin_s: float = Field(default=0.5, ge=0.0, le=10.0)
    """Hysteresis, the speed-dependent part: seconds of the ego's speed added to rss_release_margin_m (the safe
    distance grows by several metres per m/s, so a fixed margin would be crossed by every small speed change)."""

    rss_position_reference: PositionReference = "centre"
    """What entity positions (and the ego's origin) mark: 'centre' (of the body; half lengths and widths are
    subtracted to get gaps) or 'nearest_point' (positions are the nearest point of the entity, measured from
    the ego's front bumper: only widths are subtracted)."""

    ego_length_m: float = Field(default=5.0, gt=0.0, le=30.0)
    """The ego's length (for gaps between bodies)."""

    ego_width_m: float = Field(default=2.0, gt=0.0, le=5.0)
    """The ego's width."""

    headway_min_s: float = Field(default=1.0, gt=0.0, le=10.0)
    """Time headway (gap over ego speed) under which the Short_Headway cue holds."""

    action_accelerate_mps2: float = Field(default=2.0, ge=0.0, le=10.0)
    """Action model: the acceleration 'accelerate' may reach while it holds (set it to your actuators' upper
    bound)."""

    action_keep_mps2: float = Field(default=0.0, ge=-5.0, le=5.0)
    """Action model: the acceleration of 'keep' (0: constant speed)."""

    action_decelerate_mps2: float = Field(default=-3.0, ge=-15.0, lt=0.0)
    """Action model: the deceleration 'decelerate' is sure to reach (set it to your actuators' lower bound)."""

    action_stop_mps2: float = Field(default=-6.0, ge=-15.0, lt=0.0)
    """Action model: the deceleration 'stop' is sure to reach."""

    action_accelerate_hold_s: float = Field(default=4.0, ge=0.0, le=20.0)
    """'accelerate' is allowed only if the speed it reaches could then be held this long within the RSS
    distances (so a driver that always asks to speed up settles instead of being let through and braked in
    turn)."""

    action_lane_change_mps: float = Field(default=1.5, gt=0.0, le=5.0)
    """Action model: the lateral speed of a lane change."""

    default_horizon_s: float = Field(default=1.0, gt=0.0, le=10.0)
    """How long a decision holds when the step gives no ego.horizon_s and there is no previous step to take the
    interval from (a session's first step); on the long side, since a short guess would let through what a
    slow decision rate cannot take back."""

    max_horizon_s: float = Field(default=2.0, gt=0.0, le=10.0)
    """Longest horizon taken from the interval between steps (a pause in a session is not a decision period)."""

    max_entities: int = Field(default=256, ge=1)
    """Most entities one step may carry."""

    max_component_atoms: int = Field(default=14, ge=1, le=20)
    """Largest group of coupled constraints inferred exactly (2^size assignments are enumerated)."""

    session_ttl_s: float = Field(default=600.0, gt=0.0)
    """Idle time after which a session's window expires."""

    store: StoreKind = "memory"
    """Where session windows live: 'memory' (one process, the embedded default) or 'redis' (shared)."""

    redis_url: str = "redis://127.0.0.1:6379/0"
    """Redis server for the 'redis' store (and, by default, the gateway's inspector history). In cluster and
    sentinel mode only its scheme (rediss:// for TLS), credentials, database and TLS query options are used."""

    redis_cluster_nodes: Annotated[tuple[str, ...], NoDecode] = ()
    """Cluster mode: seed nodes, 'host:port,host:port' (some of the nodes are enough; the rest are discovered)."""

    redis_sentinels: Annotated[tuple[str, ...], NoDecode] = ()
    """Sentinel mode: the sentinels, 'host:port,host:port' (port 26379 when left out)."""

    redis_sentinel_service: str = ""
    """Sentinel mode: the name the sentinels monitor the master under (`sentinel monitor <name> ...`)."""

    redis_sentinel_password: SecretStr | None = None
    """Sentinel mode: the sentinels' own password (their requirepass), if they have one; the master's
    credentials come from GUARDAD_LOGIC_REDIS_URL."""

    # After the fields it combines: its validator sees them (and names the setting to fix).
    redis_mode: RedisMode = Field(default="standalone", validate_default=True)
    """How Redis is deployed: 'standalone' (the server at GUARDAD_LOGIC_REDIS_URL), 'cluster' (Redis Cluster,
    from GUARDAD_LOGIC_REDIS_CLUSTER_NODES) or 'sentinel' (the master Sentinel reports for
    GUARDAD_LOGIC_REDIS_SENTINEL_SERVICE). Used for the window store and the inspector history alike."""

    redis_prefix: str = "guardad:"
    """Key prefix; keys are <prefix>{tenant:session}:window (a Redis Cluster hash tag per session)."""

    redis_timeout_s: float = Field(default=0.2, gt=0.0)
    """Bound on each Redis call; past it the step is decided degraded (no history, conservative). It also
    counts the wait for the event loop, so at saturation a tight bound turns queueing into degraded answers
    (steps then missing from their windows): a refused connection fails at once whatever the bound."""

    redis_max_connections: int = Field(default=256, ge=1)
    """Connection pool size per process; a step waits at most redis_timeout_s for a free connection."""

    redis_wait_replicas: int = Field(default=0, ge=0, le=16)
    """Durability over latency: after each window write, WAIT until this many replicas acknowledge it (at most
    redis_wait_timeout_s); a step not acknowledged in time is answered degraded. Redis replicates
    asynchronously, so with 0 (the default) a failover can lose the last steps a dead master accepted; set to
    the number of replicas per master, an answer that is not degraded names a step every replica holds (Sentinel
    may promote a replica other than one that acknowledged). Costs one replica round trip per step
    (see bench/results/failover.md); standalone mode then uses redis-py instead of the pipelined client."""

    redis_wait_timeout_s: float = Field(default=0.05, gt=0.0)
    """Longest WAIT for the replicas' acknowledgement (GUARDAD_LOGIC_REDIS_WAIT_REPLICAS > 0); under
    redis_timeout_s, which bounds the whole call."""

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

    @field_validator("redis_wait_timeout_s")
    @classmethod
    def _wait_under_call_bound(cls, value: float, info: ValidationInfo) -> float:
        bound = info.data.get("redis_timeout_s")
        if bound is not None and value >= bound:
            raise ValueError(
                f"GUARDAD_LOGIC_REDIS_WAIT_TIMEOUT_S ({value}) must be under GUARDAD_LOGIC_REDIS_TIMEOUT_S "
                f"({bound}), which bounds the write and its WAIT together"
            )
        return value

    @field_validator("tenant_rules", mode="before")
    @classmethod
    def _split_tenant_rules(cls, value: object) -> object:
        if isinstance(value, Mapping):
            return tuple(value.items())
        if not isinstance(value, str):
            return value
        return tuple(comma_pairs(value, "GUARDAD_LOGIC_TENANT_RULES", "tenant=path"))

    @field_validator("tenant_rules")
    @classmethod
    def _check_tenant_rules(
        cls, value: tuple[tuple[str, Path], ...], info: ValidationInfo
    ) -> tuple[tuple[str, Path], ...]:
        seen: set[str] = set()
        for tenant, _ in value:
            if len(tenant) > _MAX_TENANT or any(c.isspace() for c in tenant):
                raise ValueError(
                    f"GUARDAD_LOGIC_TENANT_RULES: {tenant[:64]!r} is not a tenant name (at most {_MAX_TENANT} "
                    "characters, no spaces)"
                )
            if tenant in seen:
                raise ValueError(f"GUARDAD_LOGIC_TENANT_RULES names tenant {tenant!r} twice")
            seen.add(tenant)
        limit = info.data.get("max_tenant_rule_sets")
        if limit is not None and len(value) > limit:
            raise ValueError(
                f"GUARDAD_LOGIC_TENANT_RULES names {len(value)} tenants; the limit is {limit} "
                "(GUARDAD_LOGIC_MAX_TENANT_RULE_SETS)"
            )
        return value

    @field_validator("redis_cluster_nodes", "redis_sentinels", mode="before")
    @classmethod
    def _split_addresses(cls, value: object) -> object:
        if isinstance(value, str):
            return tuple(part.strip() for part in value.split(",") if part.strip())
        return value

    @field_validator("redis_mode")
    @classmethod
    def _check_redis_topology(cls, mode: RedisMode, info: ValidationInfo) -> RedisMode:
        # A field validator, not a model one, so the error shows only the mode, never the URL or password.
        data = info.data
        fields = ("redis_url", "redis_cluster_nodes", "redis_sentinels", "redis_sentinel_service")
        if all(f in data for f in fields):  # else a field's own error is reported
            _topology(
                mode,
                data["redis_url"],
                data["redis_cluster_nodes"],
                data["redis_sentinels"],
                data["redis_sentinel_service"],
                data.get("redis_sentinel_password"),
            )
        return mode

    @property
    def redis_topology(self) -> RedisTopology:
        """The Redis the settings describe (mode, servers, credentials)."""
        return _topology(
            self.redis_mode,
            self.redis_url,
            self.redis_cluster_nodes,
            self.redis_sentinels,
            self.redis_sentinel_service,
            self.redis_sentinel_password,
        )

    @property
    def window_length(self) -> int:
        return max(self.order, self.max_order, self.observations)


def _topology(
    mode: RedisMode,
    url: str,
    cluster_nodes: tuple[str, ...],
    sentinels: tuple[str, ...],
    sentinel_service: str,
    sentinel_password: SecretStr | None,
) -> RedisTopology:
    return RedisTopology(
        url=url,
        mode=mode,
        cluster_nodes=cluster_nodes,
        sentinels=sentinels,
        sentinel_service=sentinel_service,
        sentinel_password=sentinel_password.get_secret_value() if sentinel_password else "",
    )
