"""Extended Unified Camera Model (Khomenko et al. 2016; Basalt/Kalibr ``eucm``).

Parameters ``alpha``, ``beta``::

    d = sqrt(beta (x^2 + y^2) + z^2)
    u = fx x / (alpha d + (1 - alpha) z) + cx                 (v likewise)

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
from vispose.camera.double_sphere import two_parameters
from vispose.errors import VisposeError
from vispose.typing import F64, Mask


def eucm_project(points_cam: ArrayLike, fx: float, fy: float, cx: float, cy: float, alpha: float, beta: float) -> F64:
    """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` through the EUCM model."""
    p = points3(points_cam)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    d = np.sqrt(beta * (x * x + y * y) + z * z)
    den = alpha * d + (1.0 - alpha) * z
    den = np.where(np.abs(den) > 1e-300, den, 1e-300)
    return np.stack([fx * x / den + cx, fy * y / den + cy], axis=1)


def eucm_unproject(
    pixels_uv: ArrayLike, fx: float, fy: float, cx: float, cy: float, alpha: float, beta: float, max_angle: float
) -> tuple[F64, Mask]:
    """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)`` (closed-form EUCM inverse)."""
    uv = pixels2(pixels_uv)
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


@dataclass(frozen=True)
class EUCM(CameraBase):
    """Extended Unified Camera Model (Basalt/Kalibr ``eucm``); ``distortion`` is ``(alpha, beta)``."""

    alpha: float = 0.5
    beta: float = 1.0
    kind: ClassVar[CameraKind] = CameraKind.EUCM
    distortion_names: ClassVar[tuple[str, ...]] = ("alpha", "beta")
    max_angle_rule: ClassVar[str] = "the model's own limit, where its projection stops being one-to-one"

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", float(self.alpha))
        object.__setattr__(self, "beta", float(self.beta))
        if not (0.0 <= self.alpha < 1.0) or not (self.beta > 0.0 and math.isfinite(self.beta)):
            raise VisposeError(f"EUCM needs 0 <= alpha < 1 and beta > 0, got alpha={self.alpha}, beta={self.beta}")
        self._check_intrinsics()
        self._settle_max_angle(eucm_angle_limit(self.alpha, self.beta))

    @classmethod
    def create(
        cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float, alpha: float, beta: float,
        max_angle: float | None = None,
    ) -> EUCM:  # fmt: skip
        """Constructor with a public ``max_angle`` keyword (radians)."""
        return cls(
            int(width), int(height), float(fx), float(fy), float(cx), float(cy), float(alpha), float(beta),
            _max_angle=max_angle,
        )  # fmt: skip

    @classmethod
    def _distortion_fields(cls, distortion: Sequence[Any]) -> tuple[Any, ...]:
        alpha, beta = two_parameters(distortion, cls.kind.value)
        return (float(alpha), float(beta))

    @property
    def distortion(self) -> tuple[float, ...]:
        return (self.alpha, self.beta)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
        return eucm_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.alpha, self.beta)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``."""
        return eucm_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.alpha, self.beta, self.max_angle)


__all__ = ["EUCM", "eucm_angle_limit", "eucm_project", "eucm_unproject"]
