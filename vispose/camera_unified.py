"""Unified-family fisheye models: Double Sphere and the Extended Unified Camera Model (EUCM).

They are the Basalt ``ds`` / ``eucm`` (and Kalibr ``ds`` / ``eucm``) camera types. Same API and
conventions as :mod:`vispose.camera` (OpenCV camera frame, pixel centres at integers, unit rays).

Double Sphere (Usenko, Demmel, Cremers 2018), parameters ``xi``, ``alpha``::

    d1 = |p|,   d2 = sqrt(x^2 + y^2 + (xi d1 + z)^2)
    u = fx x / (alpha d2 + (1 - alpha)(xi d1 + z)) + cx      (v likewise with fy, y, cy)

EUCM (Khomenko et al. 2016), parameters ``alpha``, ``beta``::

    d = sqrt(beta (x^2 + y^2) + z^2)
    u = fx x / (alpha d + (1 - alpha) z) + cx                 (v likewise)

Both have closed-form inverses (used by ``unproject``). ``max_angle`` is the smaller of the
model's own limit (where the projection stops being one-to-one) and the value given.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike

from vispose.camera import F64, Mask, _CameraBase, _check_intrinsics, _pixels2, _points3
from vispose.errors import VisposeError

# ---------------------------------------------------------------------------------------------
# Double Sphere: pure functions
# ---------------------------------------------------------------------------------------------


def ds_project(points_cam: ArrayLike, fx: float, fy: float, cx: float, cy: float, xi: float, alpha: float) -> F64:
    """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` through the Double Sphere model."""
    p = _points3(points_cam)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    d1 = np.sqrt(x * x + y * y + z * z)
    zs = xi * d1 + z
    d2 = np.sqrt(x * x + y * y + zs * zs)
    den = alpha * d2 + (1.0 - alpha) * zs
    den = np.where(np.abs(den) > 1e-300, den, 1e-300)
    return np.stack([fx * x / den + cx, fy * y / den + cy], axis=1)


def ds_unproject(
    pixels_uv: ArrayLike, fx: float, fy: float, cx: float, cy: float, xi: float, alpha: float, max_angle: float
) -> tuple[F64, Mask]:
    """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)`` (closed-form Double Sphere inverse)."""
    uv = _pixels2(pixels_uv)
    mx = (uv[:, 0] - cx) / fx
    my = (uv[:, 1] - cy) / fy
    r2 = mx * mx + my * my
    inside = 1.0 - (2.0 * alpha - 1.0) * r2
    ok = inside >= 0.0 if alpha > 0.5 else np.ones_like(r2, dtype=bool)
    mz = (1.0 - alpha * alpha * r2) / (alpha * np.sqrt(np.maximum(inside, 0.0)) + 1.0 - alpha)
    disc = mz * mz + (1.0 - xi * xi) * r2
    ok &= disc >= 0.0
    k = (mz * xi + np.sqrt(np.maximum(disc, 0.0))) / (mz * mz + r2)
    rays = np.stack([k * mx, k * my, k * mz - xi], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    theta = np.arccos(np.clip(rays[:, 2], -1.0, 1.0))
    return rays, ok & (theta <= max_angle) & np.all(np.isfinite(rays), axis=1)


def ds_angle_limit(xi: float, alpha: float) -> float:
    """Largest off-axis angle (radians) the Double Sphere projection images one-to-one."""
    w1 = alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha
    w2 = (w1 + xi) / math.sqrt(2.0 * w1 * xi + xi * xi + 1.0)
    return math.acos(max(-1.0, min(1.0, -w2)))


# ---------------------------------------------------------------------------------------------
# EUCM: pure functions
# ---------------------------------------------------------------------------------------------


def eucm_project(points_cam: ArrayLike, fx: float, fy: float, cx: float, cy: float, alpha: float, beta: float) -> F64:
    """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` through the EUCM model."""
    p = _points3(points_cam)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    d = np.sqrt(beta * (x * x + y * y) + z * z)
    den = alpha * d + (1.0 - alpha) * z
    den = np.where(np.abs(den) > 1e-300, den, 1e-300)
    return np.stack([fx * x / den + cx, fy * y / den + cy], axis=1)


def eucm_unproject(
    pixels_uv: ArrayLike, fx: float, fy: float, cx: float, cy: float, alpha: float, beta: float, max_angle: float
) -> tuple[F64, Mask]:
    """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)`` (closed-form EUCM inverse)."""
    uv = _pixels2(pixels_uv)
    mx = (uv[:, 0] - cx) / fx
    my = (uv[:, 1] - cy) / fy
    r2 = mx * mx + my * my
    inside = 1.0 - (2.0 * alpha - 1.0) * beta * r2
    ok = inside >= 0.0 if alpha > 0.5 else np.ones_like(r2, dtype=bool)
    mz = (1.0 - beta * alpha * alpha * r2) / (alpha * np.sqrt(np.maximum(inside, 0.0)) + 1.0 - alpha)
    rays = np.stack([mx, my, mz], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    theta = np.arccos(np.clip(rays[:, 2], -1.0, 1.0))
    return rays, ok & (theta <= max_angle) & np.all(np.isfinite(rays), axis=1)


def eucm_angle_limit(alpha: float, beta: float) -> float:
    """Largest off-axis angle (radians) the EUCM projection images one-to-one.

    The model is valid where ``z > -w d`` with ``w = alpha/(1-alpha)`` (alpha <= 0.5) or
    ``(1-alpha)/alpha``; for a ray at angle theta that is ``cos / sqrt(beta sin^2 + cos^2) > -w``.
    """
    w = alpha / (1.0 - alpha) if alpha <= 0.5 else (1.0 - alpha) / alpha
    if w >= 1.0:
        return math.pi
    # cos(theta) < 0 at the limit: cos^2 (1 - w^2) = w^2 beta sin^2  ->  tan^2 = (1 - w^2) / (w^2 beta)
    if w <= 0.0:
        return math.pi / 2
    return math.pi - math.atan(math.sqrt((1.0 - w * w) / (w * w * beta)))


# ---------------------------------------------------------------------------------------------
# Camera classes
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DoubleSphere(_CameraBase):
    """Double Sphere fisheye model (Basalt/Kalibr ``ds``); ``distortion`` is ``(xi, alpha)``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    xi: float = 0.0
    alpha: float = 0.5
    _max_angle: float | None = field(default=None, repr=False)
    model_name: ClassVar[str] = "double_sphere"

    def __post_init__(self) -> None:
        object.__setattr__(self, "xi", float(self.xi))
        object.__setattr__(self, "alpha", float(self.alpha))
        if not (0.0 <= self.alpha < 1.0) or not math.isfinite(self.xi):
            raise VisposeError(
                f"double sphere needs 0 <= alpha < 1 and a finite xi, got xi={self.xi}, alpha={self.alpha}"
            )
        _check_intrinsics(self)
        self._settle_max_angle(ds_angle_limit(self.xi, self.alpha))

    @classmethod
    def create(
        cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float, xi: float, alpha: float,
        max_angle: float | None = None,
    ) -> DoubleSphere:  # fmt: skip
        """Constructor with a public ``max_angle`` keyword (radians)."""
        return cls(
            int(width), int(height), float(fx), float(fy), float(cx), float(cy), float(xi), float(alpha), max_angle
        )

    @property
    def distortion(self) -> tuple[float, ...]:
        return (self.xi, self.alpha)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
        return ds_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.xi, self.alpha)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``."""
        return ds_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.xi, self.alpha, self.max_angle)


@dataclass(frozen=True)
class EUCM(_CameraBase):
    """Extended Unified Camera Model (Basalt/Kalibr ``eucm``); ``distortion`` is ``(alpha, beta)``."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    alpha: float = 0.5
    beta: float = 1.0
    _max_angle: float | None = field(default=None, repr=False)
    model_name: ClassVar[str] = "eucm"

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", float(self.alpha))
        object.__setattr__(self, "beta", float(self.beta))
        if not (0.0 <= self.alpha < 1.0) or not (self.beta > 0.0 and math.isfinite(self.beta)):
            raise VisposeError(f"EUCM needs 0 <= alpha < 1 and beta > 0, got alpha={self.alpha}, beta={self.beta}")
        _check_intrinsics(self)
        self._settle_max_angle(eucm_angle_limit(self.alpha, self.beta))

    @classmethod
    def create(
        cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float, alpha: float, beta: float,
        max_angle: float | None = None,
    ) -> EUCM:  # fmt: skip
        """Constructor with a public ``max_angle`` keyword (radians)."""
        return cls(
            int(width), int(height), float(fx), float(fy), float(cx), float(cy), float(alpha), float(beta), max_angle
        )

    @property
    def distortion(self) -> tuple[float, ...]:
        return (self.alpha, self.beta)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
        return eucm_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.alpha, self.beta)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``."""
        return eucm_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.alpha, self.beta, self.max_angle)


__all__ = [
    "EUCM",
    "DoubleSphere",
    "ds_angle_limit",
    "ds_project",
    "ds_unproject",
    "eucm_angle_limit",
    "eucm_project",
    "eucm_unproject",
]
