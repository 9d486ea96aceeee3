"""From image boxes to ego-frame positions and regions, for a forward-looking camera over a flat road.

Model: a pinhole camera ``height_m`` above a flat ground plane, looking forward, pitched down by ``pitch_deg``
(no roll). A box's bottom centre is where the object touches the road; its pixel ray meets the ground at
``(x forward, y left)`` metres from the point on the road below the camera, which is the ego frame's origin.
Points at or above the horizon (or farther than ``max_range_m``) are placed at ``max_range_m`` along their
bearing. Regions split the road by lateral offset: ``|y| <= lane_half_width_m`` is ``front_center``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field, model_validator

from services.core.domain import Region

from .detection import Box


class CameraConfig(BaseModel):
    """Camera intrinsics and mounting. Defaults suit a typical forward dashcam on a passenger car.

    Give either ``hfov_deg`` (intrinsics then follow from each frame's size, square pixels, principal point
    at the centre) or the pinhole intrinsics ``fx, fy, cx, cy`` in pixels of an ``image_width x image_height``
    calibration image; frames of another size are taken to be the same camera resized, and the intrinsics
    scale with them.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    hfov_deg: float = Field(
        default=70.0,
        gt=1.0,
        lt=179.0,
        description="Horizontal field of view in degrees, used when fx/fy are not given. 70 deg sits between "
        "nuScenes' front camera (about 65) and KITTI's (about 81); wide-angle dashcams are 100-140.",
    )
    image_width: int | None = Field(
        default=None, gt=0, description="Width in pixels of the image the intrinsics fx/fy/cx/cy refer to."
    )
    image_height: int | None = Field(
        default=None, gt=0, description="Height in pixels of the image the intrinsics fx/fy/cx/cy refer to."
    )
    fx: float | None = Field(default=None, gt=0, description="Focal length in pixels, horizontal.")
    fy: float | None = Field(default=None, gt=0, description="Focal length in pixels, vertical (default fx).")
    cx: float | None = Field(default=None, description="Principal point column in pixels (default: centre).")
    cy: float | None = Field(default=None, description="Principal point row in pixels (default: centre).")
    height_m: float = Field(
        default=1.4, gt=0.1, le=10.0, description="Camera height above the road in metres (car windscreen)."
    )
    pitch_deg: float = Field(
        default=0.0,
        ge=-30.0,
        le=30.0,
        description="Downward tilt of the optical axis in degrees (positive looks down). Ignored when "
        "horizon_fraction is set.",
    )
    horizon_fraction: float | None = Field(
        default=None,
        ge=0.0,
        le=1.0,
        description="Row of the horizon as a fraction of image height (0 top, 1 bottom); sets the pitch. "
        "Easier to read off a frame than a pitch angle.",
    )
    lane_half_width_m: float = Field(
        default=1.75,
        gt=0.0,
        description="Half the ego lane's width in metres (3.5 m lanes): objects within it are front_center.",
    )
    max_range_m: float = Field(
        default=150.0, gt=1.0, description="Farthest distance reported; points beyond or above the horizon."
    )

    @model_validator(mode="after")
    def _intrinsics_complete(self) -> CameraConfig:
        if self.fx is not None and (self.image_width is None or self.image_height is None):
            raise ValueError("fx/fy/cx/cy need image_width and image_height (the calibration image size)")
        return self


@dataclass(frozen=True, slots=True)
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True, slots=True)
class GroundPoint:
    x: float  # metres forward
    y: float  # metres to the left
    region: Region


class GroundProjector:
    """Projects boxes of frames of one size to the ground plane of one camera."""

    def __init__(self, camera: CameraConfig, frame_size: tuple[int, int]) -> None:
        self.camera = camera
        self.intrinsics = intrinsics_for(camera, frame_size)
        k = self.intrinsics
        if camera.horizon_fraction is not None:
            pitch = math.atan2(k.cy - camera.horizon_fraction * frame_size[1], k.fy)
        else:
            pitch = math.radians(camera.pitch_deg)
        self._sin, self._cos = math.sin(pitch), math.cos(pitch)

    def horizon_row(self) -> float:
        """The image row of the horizon."""
        k = self.intrinsics
        return k.cy - k.fy * self._sin / self._cos

    def ground_point(self, u: float, v: float) -> GroundPoint:
        """Where the ray through pixel ``(u, v)`` meets the road (or its bearing at ``max_range_m``)."""
        k, cam = self.intrinsics, self.camera
        right = (u - k.cx) / k.fx
        down = (v - k.cy) / k.fy
        # Rotate the camera ray (right, down, 1) by the pitch into a level frame.
        down_level = down * self._cos + self._sin
        forward_level = self._cos - down * self._sin
        if down_level > 1e-9:
            t = cam.height_m / down_level
            x, y = t * forward_level, -t * right
        else:
            x, y = math.inf, 0.0
        if x > cam.max_range_m or x <= 0:
            # Above the horizon, or too far to trust: keep the bearing, clamp the range.
            x = cam.max_range_m
            y = -x * right / max(forward_level, 1e-9)
        return GroundPoint(x=x, y=y, region=region_of(y, cam.lane_half_width_m))

    def locate(self, box: Box) -> GroundPoint:
        """The ground point under a box: the bottom centre, where an object stands on the road."""
        return self.ground_point((box[0] + box[2]) / 2.0, box[3])


def intrinsics_for(camera: CameraConfig, frame_size: tuple[int, int]) -> Intrinsics:
    """Pinhole intrinsics for frames of ``frame_size`` (width, height)."""
    width, height = frame_size
    if camera.fx is not None and camera.image_width is not None and camera.image_height is not None:
        sx, sy = width / camera.image_width, height / camera.image_height
        fy = camera.fy if camera.fy is not None else camera.fx
        cx = camera.cx if camera.cx is not None else camera.image_width / 2.0
        cy = camera.cy if camera.cy is not None else camera.image_height / 2.0
        return Intrinsics(fx=camera.fx * sx, fy=fy * sy, cx=cx * sx, cy=cy * sy)
    fx = (width / 2.0) / math.tan(math.radians(camera.hfov_deg) / 2.0)
    return Intrinsics(fx=fx, fy=fx, cx=width / 2.0, cy=height / 2.0)


def region_of(y_left: float, lane_half_width: float) -> Region:
    """The front region of a point ``y_left`` metres left of the ego centre line."""
    if y_left > lane_half_width:
        return Region.FRONT_LEFT
    if y_left < -lane_half_width:
        return Region.FRONT_RIGHT
    return Region.FRONT_CENTER
