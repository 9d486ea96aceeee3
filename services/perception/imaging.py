"""Frame decoding with limits (JPEG and PNG only, size checked from the header before any pixel is decoded),
and resizing.

The header is parsed here rather than by Pillow so that the limits do not depend on Pillow's process-wide
decompression-bomb settings, and so that every rejection carries a precise reason. Pillow then opens the frame
(its header checks stay) and decodes it strictly: truncated or corrupt data is an error, with the reason.

JPEG pixels come from libjpeg-turbo through simplejpeg instead wherever it decodes the frame without a single
warning (its strict mode). Pillow's wheels decode with libjpeg-turbo too, with the same settings (accurate
integer IDCT, smooth chroma upsampling): the pixels are the same bit for bit (``tests/perception/
test_imaging.py``), in about 70% of the time, mostly because simplejpeg decodes straight into the numpy
array where Pillow's decode is followed by a copy out of its image memory. A frame simplejpeg objects to is
decoded by Pillow as before, so what is refused, and the reason given, does not change.

OpenCV resizes (several times faster than Pillow's antialiased filters, and plain bilinear sampling is what the
detectors were trained with).
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass

import cv2
import numpy as np
import simplejpeg
from PIL import Image

from services.core.errors import InvalidInput, TooLarge

from .detection import RGBImage

# Frames are small and the service parallelises across frames: OpenCV's own thread pool would only add
# hand-offs and compete for the cores (a process-wide setting).
cv2.setNumThreads(1)

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic...); C4, C8 and CC are not frames.
_SOF_MARKERS = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
# Markers without a length field: TEM, RST0..7.
_STANDALONE = frozenset({0x01, *range(0xD0, 0xD8)})
_OTHER_FORMATS = {
    b"GIF8": "GIF",
    b"BM": "BMP",
    b"II*\x00": "TIFF",
    b"MM\x00*": "TIFF",
    b"RIFF": "RIFF/WebP",
    b"\x00\x00\x00": "HEIF/AVIF or another ISO-BMFF format",
}
# Pillow modes of the JPEGs whose RGB pixels libjpeg-turbo's own conversion gives exactly as Pillow's (YCbCr or
# RGB, and greyscale); CMYK and YCCK frames keep Pillow's conversion (simplejpeg has its own).
_TURBO_MODES = frozenset({"RGB", "L"})


@dataclass(frozen=True, slots=True)
class ImageHeader:
    format: str  # "JPEG" or "PNG"
    width: int
    height: int


@dataclass(frozen=True, slots=True)
class DecodedImage:
    """Pixels plus the original size: JPEGs may be decoded at a reduced scale (``pixels`` is then smaller)."""

    pixels: RGBImage
    width: int
    height: int
    format: str

    @property
    def scale(self) -> tuple[float, float]:
        """Factors from ``pixels`` coordinates to original image coordinates."""
        return self.width / self.pixels.shape[1], self.height / self.pixels.shape[0]


def read_header(data: bytes) -> ImageHeader:
    """The format and size of a JPEG or PNG from its header; InvalidInput for anything else."""
    if not data:
        raise InvalidInput("the image is empty")
    if data.startswith(_PNG_SIGNATURE):
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise InvalidInput("corrupt PNG: the IHDR header is missing")
        width, height = struct.unpack(">II", data[16:24])
        return _checked(ImageHeader("PNG", width, height))
    if data.startswith(b"\xff\xd8"):
        return _checked(_jpeg_header(data))
    kind = next((name for magic, name in _OTHER_FORMATS.items() if data.startswith(magic)), None)
    found = f" (looks like {kind})" if kind else ""
    raise InvalidInput(f"unsupported image format{found}: send JPEG or PNG")


def _jpeg_header(data: bytes) -> ImageHeader:
    pos, end = 2, len(data)
    while pos < end:
        if data[pos] != 0xFF:
            raise InvalidInput(f"corrupt JPEG: expected a marker at byte {pos}")
        while pos < end and data[pos] == 0xFF:  # fill bytes
            pos += 1
        if pos >= end:
            break
        marker = data[pos]
        pos += 1
        if marker in _STANDALONE:
            continue
        if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
            raise InvalidInput("corrupt JPEG: no frame header before the image data")
        if pos + 2 > end:
            break
        (length,) = struct.unpack(">H", data[pos : pos + 2])
        if length < 2:
            raise InvalidInput(f"corrupt JPEG: bad segment length at byte {pos}")
        if marker in _SOF_MARKERS:
            if pos + 7 > end:
                break
            height, width = struct.unpack(">HH", data[pos + 3 : pos + 7])
            return ImageHeader("JPEG", width, height)
        pos += length
    raise InvalidInput("corrupt JPEG: truncated before the frame header")


def _checked(header: ImageHeader) -> ImageHeader:
    if header.width == 0 or header.height == 0:
        raise InvalidInput(
            f"corrupt {header.format}: the header gives a size of {header.width}x{header.height}"
        )
    return header


def decode_image(
    data: bytes,
    *,
    max_bytes: int,
    max_pixels: int,
    min_size: tuple[int, int] | None = None,
) -> DecodedImage:
    """Decode JPEG/PNG ``data`` to RGB after checking ``max_bytes`` and ``max_pixels`` (TooLarge).

    With ``min_size`` (width, height), a JPEG is decoded at the smallest DCT scale (1/2, 1/4, 1/8) that keeps
    it at least that large: several times faster for big frames that are downscaled for the network anyway.
    Corrupt data raises InvalidInput with the decoder's reason.
    """
    if len(data) > max_bytes:
        raise TooLarge(f"the image is {len(data)} bytes; the limit is {max_bytes}")
    header = read_header(data)
    pixels = header.width * header.height
    if pixels > max_pixels:
        raise TooLarge(
            f"the image is {header.width}x{header.height} = {pixels} pixels; the limit is {max_pixels}"
        )
    try:
        with Image.open(io.BytesIO(data), formats=[header.format]) as image:
            if image.size != (header.width, header.height):
                raise InvalidInput(f"corrupt {header.format}: inconsistent size headers")
            array = None
            if header.format == "JPEG" and image.mode in _TURBO_MODES:
                array = _turbo_decode(data, image.size, _draft_scale(image.size, min_size))
            if array is None:
                if min_size is not None and header.format == "JPEG":
                    image.draft("RGB", min_size)
                rgb = image.convert("RGB") if image.mode != "RGB" else image
                rgb.load()
                array = np.asarray(rgb)
    except InvalidInput:
        raise
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as exc:
        raise InvalidInput(f"corrupt {header.format}: {exc}") from exc
    return DecodedImage(pixels=array, width=header.width, height=header.height, format=header.format)


def _draft_scale(size: tuple[int, int], min_size: tuple[int, int] | None) -> int:
    """The DCT scale divisor Pillow's draft mode picks for ``min_size``: the largest of 8, 4, 2 and 1 that
    keeps the frame at least ``min_size`` (the same rule, so that both decoders give the same pixels)."""
    if min_size is None:
        return 1
    fits = min(size[0] // min_size[0], size[1] // min_size[1])
    return next((divisor for divisor in (8, 4, 2) if fits >= divisor), 1)


def _turbo_decode(data: bytes, size: tuple[int, int], divisor: int) -> RGBImage | None:
    """The JPEG's RGB pixels at 1/``divisor`` scale from libjpeg-turbo, or None where it reports an error or a
    warning (a truncated or damaged stream, a colour space it will not convert): Pillow then decides, as before.
    """
    width, height = -(-size[0] // divisor), -(-size[1] // divisor)  # rounded up, as libjpeg scales
    try:
        # The scaled size asked for exactly: simplejpeg takes the smallest DCT scale that reaches it, the
        # 1/divisor one. Its M/8 scales in between (6/8 would still fit 640x480 to 416x320) decode slower than
        # full scale (measured): libjpeg-turbo's SIMD code covers the 8x8, 4x4 and 2x2 transforms only.
        array = simplejpeg.decode_jpeg(
            data, colorspace="RGB", min_width=width, min_height=height, strict=True
        )
    except ValueError:
        return None
    if array.shape != (height, width, 3):  # another frame header than the one Pillow read: Pillow decides
        return None
    pixels: RGBImage = array
    return pixels


def resize_rgb(image: RGBImage, size: tuple[int, int]) -> RGBImage:
    """Resize an RGB image to ``(width, height)`` (a no-op when it already has that size).

    Bilinear, except when shrinking by more than 2x (a big PNG; JPEGs arrive pre-shrunk by DCT scaling), where
    bilinear sampling would alias and pixel-area averaging is used instead.
    """
    height, width = image.shape[:2]
    if (width, height) == size:
        return image
    shrinking_a_lot = size[0] * 2 < width or size[1] * 2 < height
    interpolation = cv2.INTER_AREA if shrinking_a_lot else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(image, size, interpolation=interpolation), dtype=np.uint8)
