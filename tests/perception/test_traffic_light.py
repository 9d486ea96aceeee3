"""Traffic-light colour from HSV on synthetic crops."""

from __future__ import annotations

import numpy as np
import pytest

from services.perception.traffic_light import LightColour, classify_light, crop

LIT = {"red": (255, 40, 30), "yellow": (255, 190, 20), "green": (40, 230, 170)}
DIM = (45, 40, 40)


def light(lit: str | None, *, halo_only: bool = False, horizontal: bool = False) -> np.ndarray:
    """A dark housing with three lamps (red top, yellow middle, green bottom); ``lit`` is on."""
    h, w = 90, 34
    img = np.full((h, w, 3), 25, np.uint8)
    yy, xx = np.mgrid[0:h, 0:w]
    for i, name in enumerate(("red", "yellow", "green")):
        cy, cx = 15 + 30 * i, w // 2
        dist = np.hypot(yy - cy, xx - cx)
        colour = LIT[name] if name == lit else DIM
        img[dist < 11] = colour
        if name == lit and halo_only:
            img[dist < 6] = (255, 255, 250)  # blown-out core; only the ring keeps the colour
    return img.transpose(1, 0, 2).copy() if horizontal else img


@pytest.mark.parametrize("colour", ["red", "yellow", "green"])
def test_lit_lamp_colour(colour: str) -> None:
    assert classify_light(light(colour)) is LightColour(colour)
    assert classify_light(light(colour, horizontal=True)) is LightColour(colour)


@pytest.mark.parametrize("colour", ["red", "green"])
def test_overexposed_lamp_is_read_from_its_halo(colour: str) -> None:
    assert classify_light(light(colour, halo_only=True)) is LightColour(colour)


def test_dark_grey_or_empty_crops_are_unknown() -> None:
    assert classify_light(light(None)) is LightColour.UNKNOWN
    assert classify_light(np.full((40, 20, 3), 200, np.uint8)) is LightColour.UNKNOWN  # overcast sky
    assert classify_light(np.zeros((0, 0, 3), np.uint8)) is LightColour.UNKNOWN


def test_mixed_colours_without_a_majority_are_unknown() -> None:
    img = np.zeros((20, 20, 3), np.uint8)
    img[:, :10] = LIT["red"]
    img[:, 10:] = LIT["green"]
    assert classify_light(img) is LightColour.UNKNOWN


def test_crop_clips_to_the_image() -> None:
    img = np.zeros((100, 200, 3), np.uint8)
    assert crop(img, (-10.0, -5.0, 30.2, 40.0)).shape == (40, 31, 3)
    assert crop(img, (250.0, 50.0, 300.0, 60.0)).size == 0
