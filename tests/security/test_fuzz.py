"""Fuzzing beyond the parser property tests in tests/logic: image decoding (mutated, truncated and spliced
JPEG/PNG bytes) must end in a clear InvalidInput/TooLarge, never another exception or a hang; the action and
rule parsers must stay fast on long, adversarial inputs (no super-linear backtracking)."""

from __future__ import annotations

import io
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from services.core.actions import parse_text
from services.core.errors import InvalidInput, RuleError, TooLarge
from services.logic.rules import parse_rules
from services.perception.imaging import decode_image, read_header


def _encoded(fmt: str) -> bytes:
    rng = np.random.default_rng(3)
    image = Image.fromarray(rng.integers(0, 255, (24, 32, 3), dtype=np.uint8))
    out = io.BytesIO()
    image.save(out, fmt, **({"quality": 80, "progressive": True} if fmt == "JPEG" else {}))
    return out.getvalue()


MAX_BYTES, MAX_PIXELS = 8 * 1024 * 1024, 16 * 1024 * 1024
SAMPLES = {"JPEG": _encoded("JPEG"), "PNG": _encoded("PNG")}


def _decode(data: bytes) -> None:
    started = time.monotonic()
    try:
        read_header(data)
        decoded = decode_image(data, max_bytes=MAX_BYTES, max_pixels=MAX_PIXELS)
        assert decoded.pixels.ndim == 3 and decoded.pixels.shape[2] == 3
    except (InvalidInput, TooLarge) as exc:
        assert exc.message  # a reason, not an empty error
    assert time.monotonic() - started < 2.0


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    fmt=st.sampled_from(sorted(SAMPLES)),
    edits=st.lists(st.tuples(st.integers(0, 10_000), st.integers(0, 255)), max_size=12),
    cut=st.integers(0, 10_000),
)
def test_mutated_frames_decode_or_fail_clearly(fmt: str, edits: list[tuple[int, int]], cut: int) -> None:
    data = bytearray(SAMPLES[fmt])
    for pos, value in edits:
        data[pos % len(data)] = value
    _decode(bytes(data[: max(1, cut % (len(data) + 1))]))


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=4096), st.sampled_from([b"", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"]))
def test_arbitrary_bytes_behind_a_signature_fail_clearly(noise: bytes, signature: bytes) -> None:
    _decode(signature + noise)


def test_a_header_claiming_a_huge_frame_is_refused_without_decoding() -> None:
    jpeg = bytearray(SAMPLES["JPEG"])
    sof = next(i for i in range(len(jpeg) - 1) if jpeg[i] == 0xFF and jpeg[i + 1] in (0xC0, 0xC2))
    jpeg[sof + 5 : sof + 9] = (60000).to_bytes(2, "big") + (60000).to_bytes(2, "big")  # height, width
    with pytest.raises(TooLarge):
        decode_image(bytes(jpeg), max_bytes=MAX_BYTES, max_pixels=MAX_PIXELS)


@pytest.mark.parametrize(
    "text",
    [
        "turn left and " * 20_000,
        "A) " * 30_000,
        "(" * 50_000 + "stop" + ")" * 50_000,
        "slow " + "not " * 40_000 + "down",
        "\u0000\ufffd" * 50_000,
    ],
)
def test_action_parser_is_fast_on_long_adversarial_text(text: str) -> None:
    started = time.monotonic()
    parse_text(text, {"A": "Go straight.", "B": "Stop."})
    assert time.monotonic() - started < 2.0


@pytest.mark.parametrize(
    "text",
    [
        'constraint c hard : Stop "r"\n' + "Solid_Red_Light ^ " * 20_000 + "Solid_Red_Light => c.\n",
        "(" * 50_000,
        '"' * 100_000,
        "1.0 " * 50_000,
        "Zhat(" * 20_000,
        "// " + "x" * 500_000,
    ],
)
def test_rule_parser_is_fast_and_clear_on_pathological_files(text: str) -> None:
    started = time.monotonic()
    try:
        parse_rules(text)
    except RuleError as exc:
        assert ":" in str(exc)  # file:line:col
    assert time.monotonic() - started < 3.0
