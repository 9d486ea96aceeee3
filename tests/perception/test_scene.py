"""Detections to entities and environment: class mapping, riders, lights, signs, geometry."""

from __future__ import annotations

import numpy as np

from services.core.domain import EntityClass, Region, Sign, TrafficLight
from services.perception.detection import Detection
from services.perception.geometry import CameraConfig, GroundProjector
from services.perception.labels import Category, category_of
from services.perception.scene import ObservedLight, Scene, build_scene, governing_light, merge_riders
from services.perception.traffic_light import LightColour


def scene(detections: list[Detection], pixels: np.ndarray | None = None, scale: float = 1.0) -> Scene:
    frame = (640, 480)
    if pixels is None:
        pixels = np.zeros((int(480 / scale), int(640 / scale), 3), np.uint8)
    return build_scene(
        detections,
        pixels=pixels,
        scale=(scale, scale),
        projector=GroundProjector(CameraConfig(), frame),
        frame_size=frame,
    )


def test_labels_fold_into_categories() -> None:
    assert category_of("person") is Category.PERSON
    assert category_of("Traffic_Light") is Category.TRAFFIC_LIGHT
    assert category_of("stop-sign") is Category.STOP_SIGN
    assert category_of("motorbike") is Category.MOTORCYCLE
    assert category_of("dog") is None


def test_class_mapping_and_irrelevant_labels() -> None:
    result = scene(
        [
            Detection("person", (100, 250, 130, 330), 0.9),
            Detection("car", (300, 250, 400, 320), 0.8),
            Detection("bus", (420, 200, 600, 300), 0.7),
            Detection("truck", (0, 200, 90, 300), 0.6),
            Detection("dog", (200, 300, 240, 340), 0.9),
        ]
    )
    classes = sorted(e.cls.value for e in result.entities)
    assert classes == ["bus", "car", "pedestrian", "truck"]
    distances = [e.position[0] for e in result.entities if e.position]
    assert distances == sorted(distances)  # nearest first


def test_a_person_on_a_bicycle_is_one_cyclist() -> None:
    rider = Detection("person", (200, 150, 260, 330), 0.8)
    bike = Detection("bicycle", (190, 230, 280, 340), 0.6)
    walker = Detection("person", (400, 200, 440, 330), 0.9)
    result = scene([rider, bike, walker])
    classes = sorted(e.cls.value for e in result.entities)
    assert classes == ["cyclist", "pedestrian"]
    cyclist = next(e for e in result.entities if e.cls is EntityClass.CYCLIST)
    assert cyclist.box == (190, 150, 280, 340)
    assert cyclist.score == 0.8


def test_riders_of_motorcycles_are_not_pedestrians_and_bikes_take_one_rider() -> None:
    rider = Detection("person", (200, 150, 260, 330), 0.8)
    motorbike = Detection("motorcycle", (190, 230, 280, 340), 0.7)
    assert [d.label for d in merge_riders([rider], [motorbike])] == ["motorcycle"]
    second = Detection("person", (205, 160, 255, 330), 0.5)
    labels = sorted(d.label for d in merge_riders([rider, second], [motorbike]))
    assert labels == ["motorcycle", "person"]
    # A person far above a parked bicycle (feet well below it? no: standing behind, feet lower) stays.
    behind = Detection("person", (200, 200, 260, 420), 0.8)
    assert sorted(d.label for d in merge_riders([behind], [motorbike])) == ["motorcycle", "person"]


def test_a_bicycle_alone_is_a_cyclist() -> None:
    result = scene([Detection("bicycle", (300, 260, 340, 300), 0.5)])
    assert [e.cls for e in result.entities] == [EntityClass.CYCLIST]


def test_lights_are_classified_from_their_pixels_and_the_governing_one_is_chosen() -> None:
    pixels = np.zeros((480, 640, 3), np.uint8)
    pixels[40:70, 300:320] = (255, 30, 30)  # a big red light in the middle
    pixels[40:50, 600:606] = (40, 230, 170)  # a small green light at the edge
    result = scene(
        [
            Detection("traffic light", (300, 40, 320, 70), 0.8),
            Detection("traffic light", (600, 40, 606, 50), 0.7),
        ],
        pixels,
    )
    assert [light.colour for light in result.lights] == [LightColour.RED, LightColour.GREEN]
    assert result.environment.traffic_light is TrafficLight.RED
    assert result.entities == ()


def test_light_boxes_are_reported_in_frame_coordinates_when_decoded_smaller() -> None:
    pixels = np.zeros((240, 320, 3), np.uint8)
    pixels[20:35, 150:160] = (40, 230, 170)
    result = scene([Detection("traffic light", (150, 20, 160, 35), 0.8)], pixels, scale=2.0)
    assert result.lights[0].box == (300, 40, 320, 70)
    assert result.environment.traffic_light is TrafficLight.GREEN


def test_governing_light_prefers_central_lights_and_ignores_unknown() -> None:
    centre = ObservedLight(box=(310, 10, 330, 50), score=0.5, colour=LightColour.GREEN)
    edge = ObservedLight(box=(0, 10, 21, 50), score=0.9, colour=LightColour.RED)
    dark = ObservedLight(box=(300, 0, 400, 200), score=0.9, colour=LightColour.UNKNOWN)
    assert governing_light([centre, edge, dark], 640) is TrafficLight.GREEN
    assert governing_light([dark], 640) is TrafficLight.NONE
    assert governing_light([], 640) is TrafficLight.NONE


def test_stop_signs_and_regions() -> None:
    result = scene(
        [
            Detection("stop sign", (500, 150, 530, 180), 0.6),
            Detection("stop sign", (10, 150, 40, 180), 0.5),
            Detection("car", (0, 260, 120, 330), 0.8),
            Detection("car", (280, 250, 360, 330), 0.8),
        ]
    )
    assert result.environment.signs == (Sign.STOP,)
    regions = {e.box: e.region for e in result.entities}
    assert regions[(0, 260, 120, 330)] is Region.FRONT_LEFT
    assert regions[(280, 250, 360, 330)] is Region.FRONT_CENTER
