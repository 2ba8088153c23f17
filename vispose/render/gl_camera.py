"""Uniform values that describe a camera model to ``shaders/camera.glsl``.

The GLSL side holds the projection formulas (the one GLSL copy of :mod:`vispose.camera` and
:mod:`vispose.camera_unified`); this module only packs a camera's parameters and derives the
rim quantities from the camera's own ``project``.

Models: 0 Kannala-Brandt, 1 pinhole + radtan, 2 Double Sphere, 3 EUCM. Models 0, 2 and 3 are
radially symmetric: a ray at angle theta off axis lands at normalized radius R(theta); the
field of view's image is the ellipse ``|normalized pixel| <= R(max_angle)`` (the "rim").
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from vispose.camera import KannalaBrandt, Pinhole
from vispose.camera_unified import EUCM, DoubleSphere
from vispose.errors import VisposeError

#: Pinhole: out-of-view points are pinned this far (radians) beyond max_angle, below 90 deg.
CLAMP_MARGIN = 0.05
_PINHOLE_CLAMP = math.radians(89.95)
#: Radially symmetric models: geometry farther than this beyond max_angle is discarded
#: outright (the exact per-pixel rim test decides nearer; subdivided pieces span far less).
DISCARD_MARGIN = 0.2
_SLOPE_MIN = 0.3
_H = 1e-5


def _radius(camera: Any, theta: np.ndarray) -> np.ndarray:
    """Normalized image radius R(theta) of rays at ``theta`` off axis (radially symmetric models)."""
    rays = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    return (camera.project(rays)[:, 0] - camera.cx) / camera.fx


def _model_code(camera: Any) -> tuple[int, tuple[float, float, float, float], float]:
    if isinstance(camera, KannalaBrandt):
        return 0, tuple(camera.k), 0.0  # type: ignore[return-value]
    if isinstance(camera, Pinhole):
        return 1, tuple(camera.d[:4]), float(camera.d[4])  # type: ignore[return-value]
    if isinstance(camera, DoubleSphere):
        return 2, (float(camera.xi), float(camera.alpha), 0.0, 0.0), 0.0
    if isinstance(camera, EUCM):
        return 3, (float(camera.alpha), float(camera.beta), 0.0, 0.0), 0.0
    raise VisposeError(
        f"the renderer does not support camera model {getattr(camera, 'model', type(camera).__name__)!r}",
        hint="use a kannala_brandt, pinhole, double_sphere or eucm camera",
    )


def camera_define(camera: Any) -> str:
    """The ``CAM_MODEL n`` define shaders including camera.glsl are compiled with."""
    return f"CAM_MODEL {_model_code(camera)[0]}"


def camera_uniforms(camera: Any) -> dict[str, Any]:
    """``u_cam_*`` uniforms of ``camera`` (for programs compiled with :func:`camera_define`)."""
    return dict(_camera_uniforms(camera))


@lru_cache(maxsize=32)
def _camera_uniforms(camera: Any) -> tuple[tuple[str, Any], ...]:
    model, k, k5 = _model_code(camera)
    max_angle = float(camera.max_angle)
    if model == 1:
        clamp = min(max_angle + CLAMP_MARGIN, _PINHOLE_CLAMP)
        rim, slope, discard = 0.0, 1.0, max_angle
    else:
        clamp = math.pi - 0.05
        r = _radius(camera, np.array([max_angle - _H, max_angle]))
        rim = float(r[1])
        slope = max(float((r[1] - r[0]) / _H), _SLOPE_MIN)
        discard = min(max_angle + DISCARD_MARGIN, math.pi)
    return (
        ("u_cam_fc", (camera.fx, camera.fy, camera.cx, camera.cy)),
        ("u_cam_k", k),
        ("u_cam_k5", k5),
        ("u_cam_max_angle", max_angle),
        ("u_cam_clamp_angle", float(clamp)),
        ("u_cam_rim", rim),
        ("u_cam_rim_slope", slope),
        ("u_cam_discard_angle", float(discard)),
    )


@lru_cache(maxsize=32)
def pixels_per_radian(camera: Any) -> float:
    """Largest image-space length (pixels) of one radian of ray angle inside the field of view."""
    f = max(camera.fx, camera.fy)
    model = _model_code(camera)[0]
    if model == 1:
        return f
    theta = np.linspace(1e-3, camera.max_angle, 256)
    r = _radius(camera, theta)
    radial = float(np.max(np.abs(np.gradient(r, theta))))
    tangential = float(np.max(r / np.sin(theta)))  # the image also stretches around the axis
    return f * max(radial, tangential, 1.0)


def tess_step(camera: Any, tolerance_px: float) -> float:
    """Largest angle (radians) one subdivided edge piece may span.

    The image of a straight edge is a curve whose radius is of the order of the focal length
    f (pixels per radian); a chord spanning angle a deviates from it by about f a^2 / 8, so
    a = sqrt(8 tolerance / f).
    """
    return math.sqrt(8.0 * tolerance_px / pixels_per_radian(camera))
