"""From detections to the step's entities and environment.

- Classes: detector labels fold into project classes (:mod:`services.perception.labels`); anything else
  (a dog, a bench) is dropped.
- Riders: a person standing on a bicycle or motorcycle is its rider, not a pedestrian. The pair becomes one
  entity with the union box: a cyclist, or a motorcycle. A bicycle without a rider is still a cyclist (the
  rules treat it as a vulnerable road user that may move).
- Traffic lights: each detected light's colour comes from its crop; the light that governs the ego lane is the
  largest one of known colour, with lights near the image centre favoured over lights at the edges.
- Signs: a stop sign anywhere in view puts ``stop`` in the environment's signs.
- Geometry: every entity gets an ego-frame position and region from its box (see :mod:`.geometry`);
  entities are listed nearest first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict

from services.core.domain import Entity, EntityClass, Environment, Sign, TrafficLight

from .detection import Box, Detection, RGBImage
from .geometry import GroundProjector
from .labels import Category, category_of
from .traffic_light import LightColour, classify_light, crop

RIDER_OVERLAP = 0.3  # share of the person's box that must overlap the two-wheeler's box
_ENTITY_CLASS = {
    Category.PERSON: EntityClass.PEDESTRIAN,
    Category.BICYCLE: EntityClass.CYCLIST,
    Category.CYCLIST: EntityClass.CYCLIST,
    Category.MOTORCYCLE: EntityClass.MOTORCYCLE,
    Category.CAR: EntityClass.CAR,
    Category.BUS: EntityClass.BUS,
    Category.TRUCK: EntityClass.TRUCK,
    Category.VEHICLE: EntityClass.VEHICLE,
}
_LIGHT_STATE = {
    LightColour.RED: TrafficLight.RED,
    LightColour.YELLOW: TrafficLight.YELLOW,
    LightColour.GREEN: TrafficLight.GREEN,
}


class ObservedLight(BaseModel):
    """A detected traffic light and the colour read from its pixels."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    box: tuple[float, float, float, float]
    score: float
    colour: LightColour


@dataclass(frozen=True, slots=True)
class Scene:
    entities: tuple[Entity, ...]
    environment: Environment
    lights: tuple[ObservedLight, ...]


def build_scene(
    detections: Sequence[Detection],
    *,
    pixels: RGBImage,
    scale: tuple[float, float],
    projector: GroundProjector,
    frame_size: tuple[int, int],
) -> Scene:
    """The scene of one frame. Detection boxes are in ``pixels`` coordinates; ``scale`` maps them to the
    original frame (``frame_size``), in which entity boxes and positions are reported."""
    by_category: dict[Category, list[Detection]] = {}
    for det in detections:
        category = category_of(det.label)
        if category is not None:
            by_category.setdefault(category, []).append(det)

    lights = tuple(
        ObservedLight(box=_scaled(d.box, scale), score=d.score, colour=classify_light(crop(pixels, d.box)))
        for d in by_category.get(Category.TRAFFIC_LIGHT, [])
    )
    signs = (Sign.STOP,) if by_category.get(Category.STOP_SIGN) else ()
    environment = Environment(traffic_light=governing_light(lights, frame_size[0]), signs=signs)

    participants = merge_riders(
        persons=by_category.get(Category.PERSON, []),
        two_wheelers=[*by_category.get(Category.BICYCLE, []), *by_category.get(Category.MOTORCYCLE, [])],
    )
    for category in (Category.CYCLIST, Category.CAR, Category.BUS, Category.TRUCK, Category.VEHICLE):
        participants.extend(by_category.get(category, []))

    entities = []
    for det in participants:
        box = _scaled(det.box, scale)
        point = projector.locate(box)
        entities.append(
            Entity(
                cls=_ENTITY_CLASS[category_of(det.label) or Category.VEHICLE],
                box=box,
                score=min(max(det.score, 0.0), 1.0),
                position=(round(point.x, 2), round(point.y, 2)),
                region=point.region,
            )
        )
    entities.sort(key=lambda e: e.position[0] if e.position else float("inf"))
    return Scene(entities=tuple(entities), environment=environment, lights=lights)


def merge_riders(persons: Sequence[Detection], two_wheelers: Sequence[Detection]) -> list[Detection]:
    """Persons that ride a two-wheeler are merged into it (union box, higher score); the rest stay persons.

    Each two-wheeler takes at most one rider: the person covering it best, whose feet are not below it.
    """
    free = list(persons)
    merged: list[Detection] = []
    for vehicle in sorted(two_wheelers, key=lambda d: -d.score):
        best, best_overlap = None, RIDER_OVERLAP
        for person in free:
            overlap = _overlap_of(person.box, vehicle.box)
            feet_on_it = person.box[3] <= vehicle.box[3] + 0.15 * (vehicle.box[3] - vehicle.box[1])
            if overlap >= best_overlap and feet_on_it:
                best, best_overlap = person, overlap
        if best is None:
            merged.append(vehicle)
            continue
        free.remove(best)
        union = (
            min(vehicle.box[0], best.box[0]),
            min(vehicle.box[1], best.box[1]),
            max(vehicle.box[2], best.box[2]),
            max(vehicle.box[3], best.box[3]),
        )
        merged.append(Detection(label=vehicle.label, box=union, score=max(vehicle.score, best.score)))
    return [*free, *merged]


def governing_light(lights: Sequence[ObservedLight], frame_width: int) -> TrafficLight:
    """The state of the light that most likely governs the ego lane (NONE when no colour is known)."""
    known = [light for light in lights if light.colour in _LIGHT_STATE]
    if not known:
        return TrafficLight.NONE
    half = frame_width / 2.0

    def weight(light: ObservedLight) -> float:
        x1, y1, x2, y2 = light.box
        off_centre = min(abs((x1 + x2) / 2.0 - half) / half, 1.0)
        return (x2 - x1) * (y2 - y1) * (1.0 - 0.5 * off_centre)

    return _LIGHT_STATE[max(known, key=weight).colour]


def _overlap_of(inner: Box, outer: Box) -> float:
    """Share of ``inner``'s area that lies inside ``outer``."""
    w = min(inner[2], outer[2]) - max(inner[0], outer[0])
    h = min(inner[3], outer[3]) - max(inner[1], outer[1])
    area = (inner[2] - inner[0]) * (inner[3] - inner[1])
    return max(w, 0.0) * max(h, 0.0) / area if area > 0 else 0.0


def _scaled(box: Box, scale: tuple[float, float]) -> Box:
    sx, sy = scale
    return (box[0] * sx, box[1] * sy, box[2] * sx, box[3] * sy)
