"""A perception-noise model between a simulator and the guard: it degrades the guard :class:`Step` the way
an imperfect perception stack would, so closed-loop runs can measure what unreliable perception costs.

Each effect is one setting of :class:`NoiseConfig`:

- **missed detections** per entity and step, with probability ``miss_rate``. ``burst_steps`` sets how misses
  cluster: 1 means independent misses (a fresh Bernoulli draw each step); above 1 every entity runs a two-state
  Markov chain (seen / missed) whose stationary miss probability is ``miss_rate`` and whose mean burst (run of
  consecutive misses) is ``burst_steps`` steps: P(missed -> seen) = 1 / burst_steps and
  P(seen -> missed) = miss_rate / (burst_steps * (1 - miss_rate)). Independent misses already have a mean
  burst of 1 / (1 - miss_rate) steps, so a Markov ``burst_steps`` must be at least that;
- **position and velocity noise**: zero-mean Gaussian, independent per axis and step (``position_sigma_m``,
  ``velocity_sigma_mps``);
- **class confusion**: a pedestrian reported as a cyclist or the reverse, per entity and step;
- **traffic-light flicker** (the light reported as ``none``) and **misread colour** (another colour);
- **positions only**: no velocities (a camera or lidar object list the guard must track itself), optionally
  with the ego's yaw rate (``ego.yaw_rate``, from odometry) for the tracker to turn earlier positions with.

:class:`PerceptionNoise` is stateful per entity (the Markov chains), keyed by ``entity.id`` when set and by
the entity's index in the step otherwise, and deterministic for a seed: the same steps in the same order
give the same output.
"""

from __future__ import annotations

import random
from dataclasses import dataclass

from services.core.domain import Entity, EntityClass, Environment, Step, TrafficLight

_COLOURS = (TrafficLight.RED, TrafficLight.YELLOW, TrafficLight.GREEN)
_SWAP = {EntityClass.PEDESTRIAN: EntityClass.CYCLIST, EntityClass.CYCLIST: EntityClass.PEDESTRIAN}


@dataclass(frozen=True, slots=True)
class NoiseConfig:
    """One perception-noise level. All probabilities are per entity (or per light) and per step."""

    name: str = "none"
    miss_rate: float = 0.0
    """Probability that an entity is missing from a step (the stationary rate when misses come in bursts)."""
    burst_steps: float = 1.0
    """Mean length of a run of consecutive misses, in steps; 1 = independent misses."""
    position_sigma_m: float = 0.0
    """Standard deviation of the Gaussian position error, per axis."""
    velocity_sigma_mps: float = 0.0
    """Standard deviation of the Gaussian velocity error, per axis."""
    class_confusion: float = 0.0
    """Probability that a pedestrian is reported as a cyclist, or a cyclist as a pedestrian."""
    light_flicker: float = 0.0
    """Probability that a visible traffic light is reported as none."""
    light_misread: float = 0.0
    """Probability that a visible traffic light is reported with another colour."""
    velocities: bool = True
    """Whether entities carry their velocity; False: positions only, the guard's tracker estimates motion."""
    yaw_rate: bool = False
    """Whether the steps carry the ego's yaw rate (``ego.yaw_rate``), as a vehicle's odometry gives it."""

    def __post_init__(self) -> None:
        for field in ("miss_rate", "class_confusion", "light_flicker", "light_misread"):
            value = getattr(self, field)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{field} must be a probability, got {value}")
        if self.miss_rate >= 1.0:
            raise ValueError("miss_rate must be below 1 (an entity that is never seen is not noise)")
        if self.position_sigma_m < 0.0 or self.velocity_sigma_mps < 0.0:
            raise ValueError("noise standard deviations must be non-negative")
        if self.burst_steps < 1.0:
            raise ValueError(f"burst_steps is a mean run length of at least 1, got {self.burst_steps}")
        independent_burst = 1.0 / (1.0 - self.miss_rate)
        if self.bursty and self.burst_steps < independent_burst:
            raise ValueError(
                f"burst_steps {self.burst_steps} is shorter than independent misses' own mean burst "
                f"({independent_burst:.3f} steps at miss_rate {self.miss_rate}); use 1 for independent misses"
            )

    @property
    def bursty(self) -> bool:
        """Misses follow the per-entity Markov chain rather than independent draws."""
        return self.burst_steps > 1.0 and self.miss_rate > 0.0

    @property
    def p_seen_to_missed(self) -> float:
        """The Markov chain's P(seen -> missed) (bursty misses only)."""
        return self.miss_rate / (self.burst_steps * (1.0 - self.miss_rate))

    @property
    def p_missed_to_seen(self) -> float:
        """The Markov chain's P(missed -> seen) (bursty misses only)."""
        return 1.0 / self.burst_steps


NOISE_LEVELS: dict[str, NoiseConfig] = {
    level.name: level
    for level in (
        NoiseConfig("none"),
        NoiseConfig(
            "mild",
            miss_rate=0.05,
            position_sigma_m=0.1,
            velocity_sigma_mps=0.2,
            light_flicker=0.02,
        ),
        NoiseConfig("miss20", miss_rate=0.2),
        NoiseConfig("miss20burst", miss_rate=0.2, burst_steps=3.0),
        # The degraded condition: an object list from a fusion stack on a bad day, every effect at once:
        # 10 % misses in bursts of 2 steps, 0.3 m and 0.3 m/s of white noise per axis and step (nothing filters
        # it before the guard), 5 % pedestrian/cyclist confusion, 10 % light flicker, 2 % misread lights.
        NoiseConfig(
            "degraded",
            miss_rate=0.1,
            burst_steps=2.0,
            position_sigma_m=0.3,
            velocity_sigma_mps=0.3,
            class_confusion=0.05,
            light_flicker=0.1,
            light_misread=0.02,
        ),
        # An object list without velocities (a detector with no tracker of its own): with the ego's yaw rate
        # from odometry, and without it (the tracker then takes the ego to drive straight between steps).
        NoiseConfig("positions", velocities=False, yaw_rate=True),
        NoiseConfig("positions-noyaw", velocities=False),
    )
}


class PerceptionNoise:
    """Applies one :class:`NoiseConfig` to the steps of one session, in order."""

    def __init__(self, config: NoiseConfig, seed: int) -> None:
        self.config = config
        self._rng = random.Random(seed)
        self._missed: dict[str, bool] = {}  # per entity key: missed at its last step (bursty misses)
        self._identity = config == NoiseConfig(name=config.name)

    def apply(self, step: Step) -> Step:
        """The step as the noisy perception reports it (the input step is not changed)."""
        if self._identity:
            return step
        entities = tuple(
            noisy
            for index, entity in enumerate(step.entities)
            if (noisy := self._entity(entity, index)) is not None
        )
        return step.model_copy(
            update={"entities": entities, "environment": self._environment(step.environment)}
        )

    def _entity(self, entity: Entity, index: int) -> Entity | None:
        c, rng = self.config, self._rng
        key = entity.id if entity.id is not None else f"#{index}"
        if self._is_missed(key):
            return None
        update: dict[str, object] = {}
        if entity.position is not None and c.position_sigma_m > 0.0:
            x, y = entity.position
            update["position"] = (
                x + rng.gauss(0.0, c.position_sigma_m),
                y + rng.gauss(0.0, c.position_sigma_m),
            )
        if entity.velocity is not None and c.velocity_sigma_mps > 0.0:
            vx, vy = entity.velocity
            update["velocity"] = (
                vx + rng.gauss(0.0, c.velocity_sigma_mps),
                vy + rng.gauss(0.0, c.velocity_sigma_mps),
            )
        swapped = _SWAP.get(entity.cls)
        if swapped is not None and c.class_confusion > 0.0 and rng.random() < c.class_confusion:
            update["cls"] = swapped
        if not c.velocities and entity.velocity is not None:
            update["velocity"] = None
        return entity.model_copy(update=update) if update else entity

    def _is_missed(self, key: str) -> bool:
        c, rng = self.config, self._rng
        if c.miss_rate <= 0.0:
            return False
        if not c.bursty:
            return rng.random() < c.miss_rate
        previous = self._missed.get(key)
        if previous is None:  # first sighting: start from the chain's stationary distribution
            missed = rng.random() < c.miss_rate
        elif previous:
            missed = rng.random() >= c.p_missed_to_seen
        else:
            missed = rng.random() < c.p_seen_to_missed
        self._missed[key] = missed
        return missed

    def _environment(self, environment: Environment) -> Environment:
        c, rng = self.config, self._rng
        light = environment.traffic_light
        if light == TrafficLight.NONE:
            return environment
        if c.light_flicker > 0.0 and rng.random() < c.light_flicker:
            return environment.model_copy(update={"traffic_light": TrafficLight.NONE})
        if c.light_misread > 0.0 and rng.random() < c.light_misread:
            others = [colour for colour in _COLOURS if colour != light]
            return environment.model_copy(update={"traffic_light": rng.choice(others)})
        return environment


NOISY_ENV_SEPARATOR = "+"


def split_noise(label: str) -> tuple[str, str | None]:
    """An evaluation cell's environment label as (environment, noise level): ``highway-dense+miss20`` is
    highway-dense seen through the ``miss20`` level of :data:`NOISE_LEVELS`; a label without ``+`` has none.
    Raises ValueError for an unknown level."""
    env, sep, level = label.partition(NOISY_ENV_SEPARATOR)
    if not sep:
        return label, None
    if level not in NOISE_LEVELS:
        raise ValueError(f"unknown perception-noise level {level!r} in {label!r}: {', '.join(NOISE_LEVELS)}")
    return env, level
