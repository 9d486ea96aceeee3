"""The default detector end to end on real street photos (from package registries, never committed)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from services.core.domain import EntityClass, Region
from services.perception import PerceptionCore, PerceptionSettings, imaging
from services.perception.centernet import CenterNetDetector
from tests.perception.conftest import encode


@pytest.fixture
async def core(centernet: CenterNetDetector) -> PerceptionCore:
    return PerceptionCore(PerceptionSettings(), detector=centernet)


async def test_bus_photo_has_a_bus_and_people(core: PerceptionCore, sample: Callable[[str], Path]) -> None:
    result = await core.detect(sample("bus.jpg").read_bytes())
    classes = Counter(e.cls for e in result.entities)
    assert classes[EntityClass.BUS] == 1
    assert classes[EntityClass.PEDESTRIAN] >= 2
    assert set(classes) <= {EntityClass.BUS, EntityClass.PEDESTRIAN}
    bus = next(e for e in result.entities if e.cls is EntityClass.BUS)
    assert bus.region is Region.FRONT_CENTER
    assert bus.box is not None and bus.box[2] - bus.box[0] > 0.7 * result.image_width  # it fills the frame
    assert (result.image_width, result.image_height) == (810, 1080)
    assert all(e.score is not None and e.score >= 0.3 for e in result.entities)


async def test_dog_photo_has_a_cyclist_and_a_truck_or_car(
    core: PerceptionCore, sample: Callable[[str], Path]
) -> None:
    result = await core.detect(sample("dog.jpg").read_bytes())
    classes = {e.cls for e in result.entities}
    assert EntityClass.CYCLIST in classes
    assert classes & {EntityClass.TRUCK, EntityClass.CAR}
    assert EntityClass.PEDESTRIAN not in classes  # nobody in the photo; the dog is not a road user class
    cyclist = next(e for e in result.entities if e.cls is EntityClass.CYCLIST)
    assert cyclist.box is not None
    x1, y1, x2, y2 = cyclist.box
    assert x1 < 200 < 500 < x2 and y2 > 400  # the bicycle in the middle of the frame


async def test_png_and_a_resized_dashcam_frame_give_the_same_classes(
    core: PerceptionCore, sample: Callable[[str], Path]
) -> None:
    photo = Image.open(sample("dog.jpg")).convert("RGB").resize((640, 480), Image.Resampling.BILINEAR)
    as_png = await core.detect(encode(np.asarray(photo), "PNG"))
    as_jpeg = await core.detect(encode(np.asarray(photo), "JPEG", quality=90))
    for result in (as_png, as_jpeg):
        assert (result.image_width, result.image_height) == (640, 480)
        assert EntityClass.CYCLIST in {e.cls for e in result.entities}
    assert set(as_png.timings_ms) == {"decode", "detect", "scene", "total"}


@pytest.mark.parametrize("name", ["bus.jpg", "dog.jpg"])
async def test_frames_decoded_by_libjpeg_turbo_give_the_entities_pillows_decode_gave(
    core: PerceptionCore, sample: Callable[[str], Path], monkeypatch: pytest.MonkeyPatch, name: str
) -> None:
    photo = Image.open(sample(name)).convert("RGB")
    frames = {
        "the photo as packaged": sample(name).read_bytes(),
        "640x480 q90, as benchmarked": encode(np.asarray(photo.resize((640, 480))), "JPEG", quality=90),
        "doubled, decoded at 1/2 scale": encode(
            np.asarray(photo.resize((2 * photo.width, 2 * photo.height)))
        ),
    }
    fast = {what: core.process(data) for what, data in frames.items()}
    with monkeypatch.context() as patch:
        patch.setattr(imaging, "_turbo_decode", lambda *args: None)  # every frame through Pillow, as before
        before = {what: core.process(data) for what, data in frames.items()}
    for what, result in fast.items():
        # The decoded pixels are the same bit for bit, so the entities are the same exactly (class, box, score,
        # position, region), not merely close.
        assert result.entities, what
        assert result.entities == before[what].entities, what
        assert result.environment == before[what].environment, what


def test_other_input_sizes_work(centernet_path: Path, sample: Callable[[str], Path]) -> None:
    detector = CenterNetDetector(centernet_path, input_size=(512, 384), score_threshold=0.35)
    pixels = np.asarray(Image.open(sample("bus.jpg")).convert("RGB"))
    labels = {d.label for d in detector.detect(pixels)}
    assert {"bus", "person"} <= labels
    with pytest.raises(ValueError, match="multiples of 32"):
        CenterNetDetector(centernet_path, input_size=(400, 300))
