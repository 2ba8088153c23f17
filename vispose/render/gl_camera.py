"""Uniform values that describe a camera model to ``shaders/camera.glsl``.

The GLSL side holds the projection formulas (the one GLSL copy of the models of
:mod:`vispose.camera`); this module only packs a camera's parameters and derives the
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

from vispose.camera import EUCM, CameraModel, DoubleSphere, KannalaBrandt, Pinhole
from vispose.camera.kannala_brandt import kb_distort_theta
from vispose.typing import F64, assert_never

#: Pinhole: out-of-view points are pinned this far (radians) beyond max_angle, below 90 deg.
CLAMP_MARGIN = 0.05
_PINHOLE_CLAMP = math.radians(89.95)
#: Radially symmetric models: geometry farther than this beyond max_angle is discarded
#: outright (the exact per-pixel rim test decides nearer; subdivided pieces span far less).
DISCARD_MARGIN = 0.2
_SLOPE_MIN = 0.3
_H = 1e-5


def _radius(camera: CameraModel, theta: F64) -> F64:
    """Normalized image radius R(theta) of rays at ``theta`` off axis (radially symmetric models).

    Kannala-Brandt: theta_d itself (finite up to pi; projecting a ray at pi would give ~0, since
    its direction in the image plane is lost)."""
    if isinstance(camera, KannalaBrandt):
        return kb_distort_theta(np.asarray(theta, dtype=np.float64), camera.k)
    rays = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    return (camera.project(rays)[:, 0] - camera.cx) / camera.fx


def image_angle(camera: CameraModel) -> float:
    """Largest angle off axis (radians) that the image shows, at most ``max_angle``."""
    return max(camera.image_angles().values())


def _model_code(camera: CameraModel) -> tuple[int, tuple[float, float, float, float], float]:
    """``CAM_MODEL`` number, ``u_cam_k`` and ``u_cam_k5`` of ``camera`` (the GLSL adapter)."""
    match camera:
        case KannalaBrandt():
            k = camera.k
            return 0, (k[0], k[1], k[2], k[3]), 0.0
        case Pinhole():
            d = camera.d
            return 1, (d[0], d[1], d[2], d[3]), float(d[4])
        case DoubleSphere():
            return 2, (float(camera.xi), float(camera.alpha), 0.0, 0.0), 0.0
        case EUCM():
            return 3, (float(camera.alpha), float(camera.beta), 0.0, 0.0), 0.0
        case _:
            assert_never(camera)


def camera_define(camera: CameraModel) -> str:
    """The ``CAM_MODEL n`` define shaders including camera.glsl are compiled with."""
    return f"CAM_MODEL {_model_code(camera)[0]}"


def is_linear(camera: CameraModel) -> bool:
    """Whether ``camera`` images straight lines as straight lines (a pinhole without
    distortion): its meshes are drawn without subdivision (``shaders/mesh_linear.vert.glsl``)."""
    return isinstance(camera, Pinhole) and all(float(c) == 0.0 for c in camera.d)


def camera_uniforms(camera: CameraModel) -> dict[str, Any]:
    """``u_cam_*`` uniforms of ``camera`` (for programs compiled with :func:`camera_define`)."""
    return dict(_camera_uniforms(camera))


@lru_cache(maxsize=32)
def _camera_uniforms(camera: CameraModel) -> tuple[tuple[str, Any], ...]:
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
def pixels_per_radian(camera: CameraModel) -> float:
    """Largest image-space length (pixels) of one radian of ray angle inside the image (the field
    of view up to :func:`image_angle`: finite also for a ``max_angle`` of 180 degrees)."""
    f = max(camera.fx, camera.fy)
    model = _model_code(camera)[0]
    if model == 1:
        return f
    # only what lands in the image needs the fine pieces (beyond it nothing is seen)
    theta = np.linspace(1e-3, max(image_angle(camera), 2e-3), 256)
    r = _radius(camera, theta)
    radial = float(np.max(np.abs(np.gradient(r, theta))))
    tangential = float(np.max(r / np.sin(theta)))  # the image also stretches around the axis
    return f * max(radial, tangential, 1.0)


def tess_step(camera: CameraModel, tolerance_px: float) -> float:
    """Largest angle (radians) one subdivided edge piece may span.

    The image of a straight edge is a curve whose radius is of the order of the focal length
    f (pixels per radian); a chord spanning angle a deviates from it by about f a^2 / 8, so
    a = sqrt(8 tolerance / f).
    """
    return math.sqrt(8.0 * tolerance_px / pixels_per_radian(camera))
