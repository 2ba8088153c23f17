"""Which part of the image the viewport's composite covers, and the camera that renders exactly
that part (a cropped, resized copy of the calibrated camera): pure functions of the view."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from vispose.camera import CameraModel
from vispose.gui.viewport import ViewTransform
from vispose.typing import F64


def crop_camera(
    camera: CameraModel, scaled_size: tuple[int, int], x0: int, y0: int, width: int, height: int
) -> CameraModel:
    """The camera of the ``width x height`` window at ``(x0, y0)`` of the image resized to
    ``scaled_size``: the same lens, principal point shifted by the window origin, so rendering
    with it draws exactly that part of the (resized) image."""
    cam = camera.resized(*scaled_size)
    return replace(cam, width=int(width), height=int(height), cx=cam.cx - x0, cy=cam.cy - y0)


@dataclass(frozen=True)
class CropPlan:
    """Which part of the image the composite covers: the window ``(x0, y0, width, height)`` of
    the image resized to ``scaled_size`` (``sx``, ``sy``: resized pixels per image pixel, <= 1)."""

    sx: float
    sy: float
    x0: int
    y0: int
    width: int
    height: int
    scaled_size: tuple[int, int]

    def image_rect(self) -> tuple[float, float, float, float]:
        """The covered image rectangle in image pixel-edge coordinates ``(u0, v0, u1, v1)``."""
        return (
            self.x0 / self.sx - 0.5,
            self.y0 / self.sy - 0.5,
            (self.x0 + self.width) / self.sx - 0.5,
            (self.y0 + self.height) / self.sy - 0.5,
        )

    def window_pixel(self, uv: F64) -> tuple[int, int]:
        """Integer ``(col, row)`` inside the window of image pixel ``uv``."""
        return int(math.floor((uv[0] + 0.5) * self.sx)) - self.x0, int(math.floor((uv[1] + 0.5) * self.sy)) - self.y0


def display_scale(zoom: float) -> float:
    """Resolution (fraction of the frame's) the viewport needs at ``zoom``: the zoom rounded up to
    an eighth of an octave (at most 9 % more pixels than the screen shows), at most 1, so that
    zooming does not re-decode at every step."""
    if zoom >= 1.0:
        return 1.0
    return float(min(1.0, 2.0 ** (math.ceil(math.log2(max(zoom, 1e-3)) * 8.0 - 1e-9) / 8.0)))


def plan_crop(view: ViewTransform, camera: CameraModel, scale: float | None = None) -> CropPlan | None:
    """The composite window for the visible part of the image (None when nothing is visible),
    at ``scale`` (default :func:`display_scale` of the zoom)."""
    s = display_scale(view.zoom) if scale is None else float(min(1.0, scale))
    W, H = camera.width, camera.height
    sw, sh = (W, H) if s == 1.0 else (max(1, int(round(W * s))), max(1, int(round(H * s))))
    sx, sy = sw / W, sh / H
    u0, v0, u1, v1 = view.visible_image_rect()
    x0 = int(max(0, math.floor((u0 + 0.5) * sx)))
    y0 = int(max(0, math.floor((v0 + 0.5) * sy)))
    x1 = int(min(sw, math.ceil((u1 + 0.5) * sx)))
    y1 = int(min(sh, math.ceil((v1 + 0.5) * sy)))
    if x1 - x0 < 1 or y1 - y0 < 1:
        return None
    return CropPlan(sx, sy, x0, y0, x1 - x0, y1 - y0, (sw, sh))


__all__ = ["CropPlan", "crop_camera", "display_scale", "plan_crop"]
