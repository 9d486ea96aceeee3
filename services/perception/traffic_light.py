"""Traffic-light colour from a crop of the detected light, by counting lit pixels per hue band in HSV.

A lit lamp is bright and saturated; the housing is dark and the sky is unsaturated, so only the lamp (and its
glow) passes the mask. The hue of those pixels says red, yellow (amber) or green; too few lit pixels, or no
clear majority, says unknown. The lamp's core is often blown out to white, which is why the saturation bar
is modest: the coloured halo around it is what gets counted.
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np

from .detection import Box, RGBImage

# Hue bands in degrees. Traffic "green" is bluish (LED signals sit near 160-180 deg), amber near 30-50 deg.
_RED = ((0.0, 20.0), (330.0, 360.0))
_YELLOW = ((20.0, 70.0),)
_GREEN = ((80.0, 210.0),)
MIN_VALUE = 0.55  # brightness of a lit pixel (0..1)
MIN_SATURATION = 0.35
MIN_LIT_FRACTION = 0.015  # of the crop's pixels
MIN_LIT_PIXELS = 4
MAJORITY = 0.6  # share of the coloured lit pixels that the winning colour needs


class LightColour(StrEnum):
    RED = "red"
    YELLOW = "yellow"
    GREEN = "green"
    UNKNOWN = "unknown"


def crop(image: RGBImage, box: Box) -> RGBImage:
    """The pixels inside ``box`` (clipped to the image; possibly empty)."""
    height, width = image.shape[:2]
    x1, y1 = max(int(box[0]), 0), max(int(box[1]), 0)
    x2, y2 = min(int(np.ceil(box[2])), width), min(int(np.ceil(box[3])), height)
    return image[y1 : max(y2, y1), x1 : max(x2, x1)]


def classify_light(pixels: RGBImage) -> LightColour:
    """The colour of the lit lamp in an RGB crop of a traffic light."""
    if pixels.size == 0:
        return LightColour.UNKNOWN
    rgb = pixels.reshape(-1, 3).astype(np.float32) / 255.0
    high = rgb.max(axis=1)
    low = rgb.min(axis=1)
    chroma = high - low
    saturation = np.where(high > 0, chroma / np.maximum(high, 1e-6), 0.0)
    lit = (high >= MIN_VALUE) & (saturation >= MIN_SATURATION) & (chroma > 0)
    if lit.sum() < max(MIN_LIT_PIXELS, MIN_LIT_FRACTION * len(rgb)):
        return LightColour.UNKNOWN
    hue = _hue_degrees(rgb[lit], high[lit], chroma[lit])
    counts = {
        LightColour.RED: _in_bands(hue, _RED),
        LightColour.YELLOW: _in_bands(hue, _YELLOW),
        LightColour.GREEN: _in_bands(hue, _GREEN),
    }
    total = sum(counts.values())
    colour, best = max(counts.items(), key=lambda item: item[1])
    if total < MIN_LIT_PIXELS or best < MAJORITY * total:
        return LightColour.UNKNOWN
    return colour


def _hue_degrees(rgb: np.ndarray, high: np.ndarray, chroma: np.ndarray) -> np.ndarray:
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    hue = np.where(
        high == r,
        ((g - b) / chroma) % 6.0,
        np.where(high == g, (b - r) / chroma + 2.0, (r - g) / chroma + 4.0),
    )
    return np.asarray(hue * 60.0)


def _in_bands(hue: np.ndarray, bands: tuple[tuple[float, float], ...]) -> int:
    return int(sum(int(((hue >= lo) & (hue < hi)).sum()) for lo, hi in bands))
