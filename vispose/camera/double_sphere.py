"""Double Sphere fisheye model (Usenko, Demmel, Cremers 2018; Basalt/Kalibr ``ds``).

Parameters ``xi``, ``alpha``::

    d1 = |p|,   d2 = sqrt(x^2 + y^2 + (xi d1 + z)^2)
    u = fx x / (alpha d2 + (1 - alpha)(xi d1 + z)) + cx      (v likewise with fy, y, cy)

It has a closed-form inverse (used by ``unproject``). ``max_angle`` is the smaller of the
model's own limit (where the projection stops being one-to-one) and the value given.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from vispose.camera.base import CameraBase, CameraKind, pixels2, points3
from vispose.errors import VisposeError
from vispose.typing import F64, Mask


def ds_project(points_cam: ArrayLike, fx: float, fy: float, cx: float, cy: float, xi: float, alpha: float) -> F64:
    """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` through the Double Sphere model."""
    p = points3(points_cam)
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
    uv = pixels2(pixels_uv)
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


def two_parameters(distortion: Sequence[Any], model: str) -> tuple[Any, Any]:
    """The two parameters of a unified-family model (Double Sphere, EUCM) from a ``distortion`` list."""
    if len(distortion) != 2:
        raise VisposeError(f"{model} needs 2 distortion values, got {len(distortion)}", key="distortion")
    return distortion[0], distortion[1]


@dataclass(frozen=True)
class DoubleSphere(CameraBase):
    """Double Sphere fisheye model (Basalt/Kalibr ``ds``); ``distortion`` is ``(xi, alpha)``."""

    xi: float = 0.0
    alpha: float = 0.5
    kind: ClassVar[CameraKind] = CameraKind.DOUBLE_SPHERE
    distortion_names: ClassVar[tuple[str, ...]] = ("xi", "alpha")
    max_angle_rule: ClassVar[str] = "the model's own limit, where its projection stops being one-to-one"

    def __post_init__(self) -> None:
        object.__setattr__(self, "xi", float(self.xi))
        object.__setattr__(self, "alpha", float(self.alpha))
        if not (0.0 <= self.alpha < 1.0) or not math.isfinite(self.xi):
            raise VisposeError(
                f"double sphere needs 0 <= alpha < 1 and a finite xi, got xi={self.xi}, alpha={self.alpha}"
            )
        self._check_intrinsics()
        self._settle_max_angle(ds_angle_limit(self.xi, self.alpha))

    @classmethod
    def create(
        cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float, xi: float, alpha: float,
        max_angle: float | None = None,
    ) -> DoubleSphere:  # fmt: skip
        """Constructor with a public ``max_angle`` keyword (radians)."""
        return cls(
            int(width), int(height), float(fx), float(fy), float(cx), float(cy), float(xi), float(alpha),
            _max_angle=max_angle,
        )  # fmt: skip

    @classmethod
    def _distortion_fields(cls, distortion: Sequence[Any]) -> tuple[Any, ...]:
        xi, alpha = two_parameters(distortion, cls.kind.value)
        return (float(xi), float(alpha))

    @property
    def distortion(self) -> tuple[float, ...]:
        return (self.xi, self.alpha)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
        return ds_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.xi, self.alpha)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``."""
        return ds_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.xi, self.alpha, self.max_angle)


__all__ = ["DoubleSphere", "ds_angle_limit", "ds_project", "ds_unproject"]
