"""Ground-plane geometry: boxes to ego-frame positions and regions."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from services.core.domain import Region
from services.perception.geometry import CameraConfig, GroundProjector, intrinsics_for, region_of


def project(camera: CameraConfig, size: tuple[int, int], x: float, y: float) -> tuple[float, float]:
    """Forward model: the pixel where ground point (x forward, y left) appears."""
    k = intrinsics_for(camera, size)
    projector = GroundProjector(camera, size)
    pitch = math.atan2(k.cy - projector.horizon_row(), k.fy)
    # Level frame (right, down, forward) -> camera frame pitched down.
    right, down, forward = -y, camera.height_m, x
    cam_down = down * math.cos(pitch) - forward * math.sin(pitch)
    cam_forward = forward * math.cos(pitch) + down * math.sin(pitch)
    return k.cx + k.fx * right / cam_forward, k.cy + k.fy * cam_down / cam_forward


def test_bottom_centre_of_a_level_camera() -> None:
    camera = CameraConfig(hfov_deg=90.0, height_m=1.5)
    point = GroundProjector(camera, (640, 480)).ground_point(320, 480)
    # fx = 320, the bottom row is 240 px below the horizon: distance = 1.5 * 320 / 240.
    assert point.x == pytest.approx(2.0)
    assert point.y == pytest.approx(0.0)
    assert point.region is Region.FRONT_CENTER


@given(
    x=st.floats(3.0, 100.0),
    y=st.floats(-15.0, 15.0),
    pitch=st.floats(-5.0, 10.0),
    hfov=st.floats(40.0, 120.0),
)
def test_projection_round_trips(x: float, y: float, pitch: float, hfov: float) -> None:
    camera = CameraConfig(hfov_deg=hfov, pitch_deg=pitch, height_m=1.4)
    u, v = project(camera, (1280, 720), x, y)
    point = GroundProjector(camera, (1280, 720)).ground_point(u, v)
    assert point.x == pytest.approx(x, rel=1e-6)
    assert point.y == pytest.approx(y, rel=1e-6, abs=1e-6)


def test_horizon_fraction_sets_the_pitch() -> None:
    by_pitch = CameraConfig(hfov_deg=60.0, pitch_deg=5.0)
    row = GroundProjector(by_pitch, (640, 480)).horizon_row()
    by_horizon = CameraConfig(hfov_deg=60.0, horizon_fraction=row / 480)
    a = GroundProjector(by_pitch, (640, 480)).ground_point(400, 400)
    b = GroundProjector(by_horizon, (640, 480)).ground_point(400, 400)
    assert (a.x, a.y) == pytest.approx((b.x, b.y))
    assert row < 240  # looking down puts the horizon above the image centre


def test_points_above_the_horizon_keep_their_bearing_at_max_range() -> None:
    camera = CameraConfig(max_range_m=120.0)
    projector = GroundProjector(camera, (640, 480))
    left, right = projector.ground_point(100, 100), projector.ground_point(600, 239)
    assert left.x == right.x == 120.0
    assert left.y > 0 > right.y
    assert left.region is Region.FRONT_LEFT and right.region is Region.FRONT_RIGHT


def test_lower_boxes_are_closer() -> None:
    projector = GroundProjector(CameraConfig(), (640, 480))
    distances = [projector.locate((300, 200, 340, bottom)).x for bottom in (260, 300, 360, 480)]
    assert distances == sorted(distances, reverse=True)


def test_intrinsics_scale_with_the_frame() -> None:
    camera = CameraConfig(fx=1266.0, cx=816.0, cy=491.0, image_width=1600, image_height=900)
    full = GroundProjector(camera, (1600, 900)).ground_point(900, 700)
    half = GroundProjector(camera, (800, 450)).ground_point(450, 350)
    assert (full.x, full.y) == pytest.approx((half.x, half.y))
    k = intrinsics_for(camera, (800, 450))
    assert (k.fx, k.fy, k.cx, k.cy) == (633.0, 633.0, 408.0, 245.5)


def test_intrinsics_need_the_calibration_size() -> None:
    with pytest.raises(ValidationError, match="image_width"):
        CameraConfig(fx=1000.0)


def test_regions_split_at_the_lane_half_width() -> None:
    assert region_of(1.75, 1.75) is Region.FRONT_CENTER
    assert region_of(-1.75, 1.75) is Region.FRONT_CENTER
    assert region_of(1.76, 1.75) is Region.FRONT_LEFT
    assert region_of(-1.76, 1.75) is Region.FRONT_RIGHT
