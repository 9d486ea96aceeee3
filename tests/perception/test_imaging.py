"""Frame decoding: formats, limits checked from the header before decoding, corrupt input."""

from __future__ import annotations

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from services.core.errors import InvalidInput, TooLarge
from services.perception import imaging
from services.perception.imaging import DecodedImage, decode_image, read_header, resize_rgb
from tests.perception.conftest import encode


def decode(data: bytes, min_size: tuple[int, int] | None = None) -> DecodedImage:
    return decode_image(data, max_bytes=10_000_000, max_pixels=20_000_000, min_size=min_size)


def gradient(w: int = 64, h: int = 48) -> np.ndarray:
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 255 // w, y * 255 // h, np.full_like(x, 128)], axis=-1).astype(np.uint8)


def photo_like(w: int, h: int) -> np.ndarray:
    """Smooth gradients with noise on top: non-trivial DCT coefficients in every block, like a camera frame."""
    noise = np.random.default_rng(w * h).integers(-40, 41, (h, w, 3))
    return np.clip(gradient(w, h).astype(int) + noise, 0, 255).astype(np.uint8)


def pillow_decode(data: bytes, min_size: tuple[int, int] | None = None) -> np.ndarray:
    """How decode_image decoded a JPEG before simplejpeg: Pillow's own strict decode (draft mode for min_size)."""
    with Image.open(io.BytesIO(data), formats=["JPEG"]) as image:
        if min_size is not None:
            image.draft("RGB", min_size)
        return np.asarray(image.convert("RGB"))


def png_header_only(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    chunk = struct.pack(">I", len(ihdr)) + b"IHDR" + ihdr + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    return b"\x89PNG\r\n\x1a\n" + chunk


@pytest.mark.parametrize(
    ("fmt", "params"),
    [("JPEG", {"quality": 90}), ("JPEG", {"progressive": True}), ("PNG", {}), ("PNG", {"optimize": True})],
)
def test_jpeg_and_png_decode_to_rgb(fmt: str, params: dict[str, object]) -> None:
    data = encode(gradient(), fmt, **params)
    header = read_header(data)
    assert (header.format, header.width, header.height) == (fmt, 64, 48)
    image = decode(data)
    assert image.pixels.shape == (48, 64, 3) and image.pixels.dtype == np.uint8
    assert image.scale == (1.0, 1.0)
    assert np.abs(image.pixels.astype(int) - gradient()).mean() < 4


def test_grey_and_rgba_frames_become_rgb() -> None:
    grey = encode(gradient()[..., 0], "JPEG")
    rgba = encode(np.dstack([gradient(), np.full((48, 64), 200, np.uint8)]), "PNG")
    assert decode(grey).pixels.shape == (48, 64, 3)
    assert decode(rgba).pixels.shape == (48, 64, 3)


def test_big_jpegs_decode_at_a_reduced_scale_but_report_the_original_size() -> None:
    data = encode(np.zeros((1200, 1600, 3), np.uint8), "JPEG")
    image = decode(data, min_size=(416, 320))
    assert (image.width, image.height) == (1600, 1200)
    assert image.pixels.shape == (600, 800, 3)  # 1/4 would be 400x300, smaller than the network input
    assert image.scale == (2.0, 2.0)


def test_byte_limit() -> None:
    data = encode(gradient(), "PNG")
    with pytest.raises(TooLarge, match="bytes"):
        decode_image(data, max_bytes=len(data) - 1, max_pixels=10**9)


def test_pixel_limit_is_checked_from_the_header_before_decoding() -> None:
    # Headers that promise huge images and carry no pixel data: a decoder would fail, the limit answers first.
    with pytest.raises(TooLarge, match="100000x100000"):
        decode(png_header_only(100_000, 100_000))
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, 60000, 60000, 1) + b"\x01\x11\x00"
    with pytest.raises(TooLarge, match="60000x60000"):
        decode(b"\xff\xd8" + sof)
    with pytest.raises(TooLarge, match="pixels"):
        decode_image(encode(gradient(), "JPEG"), max_bytes=10**7, max_pixels=64 * 48 - 1)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "empty"),
        (b"GIF89a" + b"\x00" * 20, "GIF"),
        (b"BM" + b"\x00" * 40, "BMP"),
        (b"RIFF\x00\x00\x00\x00WEBPVP8 ", "WebP"),
        (b"hello, this is not an image", "unsupported image format"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 30, "IHDR"),
        (b"\xff\xd8\xff\xe0\x00", "truncated"),
        (b"\xff\xd8\xff\xda\x00\x08", "no frame header"),
        (png_header_only(0, 10), "0x10"),
    ],
)
def test_unsupported_and_corrupt_headers(data: bytes, reason: str) -> None:
    with pytest.raises(InvalidInput, match=reason):
        decode(data)


def test_corrupt_pixel_data_is_invalid_input_with_the_reason() -> None:
    jpeg = encode(gradient(256, 256), "JPEG")
    with pytest.raises(InvalidInput, match="corrupt JPEG"):
        decode(jpeg[: len(jpeg) // 2])
    png = bytearray(encode(gradient(256, 256), "PNG"))
    idat = png.index(b"IDAT")
    png[idat + 20 : idat + 60] = b"\xff" * 40
    with pytest.raises(InvalidInput, match="corrupt PNG"):
        decode(bytes(png))
    with pytest.raises(InvalidInput, match="corrupt PNG"):
        decode(png_header_only(64, 48))


def test_resize_keeps_content_when_shrinking_a_little_or_a_lot() -> None:
    image = gradient(640, 480)
    assert resize_rgb(image, (640, 480)) is image
    for size in ((416, 320), (160, 120)):
        small = resize_rgb(image, size)
        assert small.shape == (size[1], size[0], 3) and small.dtype == np.uint8
        # A smooth gradient stays a gradient: left-to-right red ramp, top-to-bottom green ramp.
        assert small[:, -1, 0].mean() > small[:, 0, 0].mean() + 200
        assert small[-1, :, 1].mean() > small[0, :, 1].mean() + 200


def test_a_truncated_jpeg_is_refused_in_draft_mode_too() -> None:
    # Draft mode (decoding at 1/2 scale here) reads the whole entropy-coded stream: a cut one still fails.
    noise = np.random.default_rng(0).integers(0, 256, (960, 1280, 3), dtype=np.uint8)
    data = encode(noise, "JPEG")
    assert decode(data, min_size=(416, 320)).pixels.shape == (480, 640, 3)
    for cut in (len(data) // 2, len(data) - 64, len(data) - 2, len(data) - 1):
        # libjpeg-turbo's strict mode refuses the cut stream (down to a missing end-of-image marker), and
        # Pillow, which then decodes it, refuses it with the reason it always gave.
        assert imaging._turbo_decode(data[:cut], (1280, 960), 2) is None
        with pytest.raises(InvalidInput, match="corrupt JPEG: image file is truncated"):
            decode(data[:cut], min_size=(416, 320))


@pytest.mark.parametrize(
    ("size", "params"),
    [
        ((640, 480), {"quality": 90}),  # the benchmark's frames (4:2:0)
        ((640, 480), {"progressive": True}),
        ((640, 480), {"subsampling": 0}),  # 4:4:4
        ((640, 480), {"subsampling": 1, "optimize": True}),  # 4:2:2, optimised Huffman tables
        ((640, 480), {"restart_marker_blocks": 4}),
        ((53, 37), {"quality": 75}),  # partial blocks at the edges
        ((1280, 960), {"quality": 90}),  # decoded at 1/2 scale
        ((2000, 1500), {"progressive": True}),  # decoded at 1/4 scale
    ],
)
def test_jpegs_decode_to_the_pixels_pillow_gave_bit_for_bit(
    size: tuple[int, int], params: dict[str, object]
) -> None:
    data = encode(photo_like(*size), "JPEG", **params)
    for min_size in (None, (416, 320)):
        divisor = imaging._draft_scale(size, min_size)
        fast = imaging._turbo_decode(data, size, divisor)
        assert fast is not None  # a clean frame takes the libjpeg-turbo path...
        expected = pillow_decode(data, min_size)
        assert fast.shape == expected.shape and np.array_equal(fast, expected)  # ...with Pillow's pixels
        image = decode(data, min_size=min_size)
        assert np.array_equal(image.pixels, expected) and (image.width, image.height) == size


def test_grey_jpegs_decode_to_pillows_pixels() -> None:
    data = encode(photo_like(640, 480)[..., 0], "JPEG")
    assert imaging._turbo_decode(data, (640, 480), 1) is not None
    assert np.array_equal(decode(data).pixels, pillow_decode(data))


def test_cmyk_jpegs_keep_pillows_conversion() -> None:
    out = io.BytesIO()
    Image.fromarray(photo_like(64, 48)).convert("CMYK").save(out, "JPEG")
    data = out.getvalue()
    image = decode(data)
    assert image.pixels.shape == (48, 64, 3)
    assert np.array_equal(image.pixels, pillow_decode(data))


def test_a_damaged_stream_libjpeg_only_warns_about_is_still_accepted_as_before() -> None:
    # Pillow ignores libjpeg's warnings ("Corrupt JPEG data: bad Huffman code" and the like) and decodes what
    # it can; simplejpeg's strict mode refuses such a frame, and Pillow decodes it: accepted, as before.
    data = encode(gradient(), "JPEG")
    scan = data.index(b"\xff\xda")
    for pos in range(len(data) - 3, scan + 20, -1):
        damaged = bytearray(data)
        damaged[pos] ^= 0xFF
        if imaging._turbo_decode(bytes(damaged), (64, 48), 1) is None:
            break
    else:
        pytest.fail("no single flipped byte made libjpeg-turbo warn")
    assert np.array_equal(decode(bytes(damaged)).pixels, pillow_decode(bytes(damaged)))
