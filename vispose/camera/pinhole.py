"""Pinhole camera with radial-tangential distortion ``(k1, k2, p1, p2, k3)`` (OpenCV, Kalibr ``radtan``).

xn = x / z, yn = y / z, r2 = xn^2 + yn^2, radial = 1 + k1 r2 + k2 r2^2 + k3 r2^3
xd = xn radial + 2 p1 xn yn + p2 (r2 + 2 xn^2),   yd = yn radial + p1 (r2 + 2 yn^2) + 2 p2 xn yn
u = fx xd + cx,   v = fy yd + cy
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from vispose.camera.base import EPS, CameraBase, CameraKind, check_distortion, pixels2, points3
from vispose.errors import VisposeError
from vispose.typing import F64, Mask

Radtan = tuple[float, float, float, float, float]


def radtan_distort(xn: F64, yn: F64, d: Radtan) -> tuple[F64, F64]:
    """Apply radtan (k1, k2, p1, p2, k3) to normalized coordinates."""
    k1, k2, p1, p2, k3 = d
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    return xd, yd


def _radtan_jacobian(xn: F64, yn: F64, d: Radtan) -> tuple[F64, F64, F64, F64]:
    k1, k2, p1, p2, k3 = d
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2 * k2 + r2 * 3 * k3)  # d radial / d r2
    dxx = radial + xn * dradial * 2 * xn + 2 * p1 * yn + p2 * 6 * xn
    dxy = xn * dradial * 2 * yn + 2 * p1 * xn + p2 * 2 * yn
    dyx = yn * dradial * 2 * xn + p1 * 2 * xn + 2 * p2 * yn
    dyy = radial + yn * dradial * 2 * yn + p1 * 6 * yn + 2 * p2 * xn
    return dxx, dxy, dyx, dyy


def pinhole_project(points_cam: ArrayLike, fx: float, fy: float, cx: float, cy: float, d: Radtan) -> F64:
    """Project points ``(N, 3)`` to pixels ``(N, 2)`` through a pinhole with radtan distortion.

    Points with z <= 0 are projected through |z| (their pixels are meaningless; ``valid`` says so).
    """
    p = points3(points_cam)
    z = np.where(np.abs(p[:, 2]) > EPS, p[:, 2], EPS)
    xn, yn = p[:, 0] / z, p[:, 1] / z
    xd, yd = radtan_distort(xn, yn, d)
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def pinhole_unproject(
    pixels_uv: ArrayLike,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    d: Radtan,
    max_angle: float,
    iterations: int = 20,
) -> tuple[F64, Mask]:
    """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``: 2-D Newton on the radtan map."""
    uv = pixels2(pixels_uv)
    xd = (uv[:, 0] - cx) / fx
    yd = (uv[:, 1] - cy) / fy
    xn, yn = xd.copy(), yd.copy()
    if any(d):
        for _ in range(iterations):
            fxv, fyv = radtan_distort(xn, yn, d)
            ex, ey = fxv - xd, fyv - yd
            a, b, c, e = _radtan_jacobian(xn, yn, d)
            det = a * e - b * c
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (e * ex - b * ey) / det
            dy = (-c * ex + a * ey) / det
            xn -= dx
            yn -= dy
            if np.all(np.abs(dx) + np.abs(dy) < 1e-15):
                break
        fxv, fyv = radtan_distort(xn, yn, d)
        residual = np.hypot(fxv - xd, fyv - yd)
    else:
        residual = np.zeros_like(xd)
    rays = np.stack([xn, yn, np.ones_like(xn)], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    valid = (residual < 1e-9) & (np.arccos(np.clip(rays[:, 2], -1, 1)) <= max_angle)
    return rays, valid & np.all(np.isfinite(rays), axis=1)


@dataclass(frozen=True)
class Pinhole(CameraBase):
    """Pinhole camera with optional radial-tangential distortion ``(k1, k2, p1, p2, k3)``.

    ``max_angle`` defaults to 1.2 x the angle of the farthest image corner, below 89 degrees.
    """

    d: Radtan = (0.0, 0.0, 0.0, 0.0, 0.0)
    kind: ClassVar[CameraKind] = CameraKind.PINHOLE
    distortion_names: ClassVar[tuple[str, ...]] = ("k1", "k2", "p1", "p2", "k3")
    max_angle_rule: ClassVar[str] = "1.2 x the angle of the image's farthest corner, below 89 deg"

    def __post_init__(self) -> None:
        d = [float(v) for v in self.d]
        if len(d) == 4:
            d.append(0.0)
        if len(d) != 5:
            raise VisposeError(f"radtan distortion needs 4 or 5 coefficients, got {len(d)}")
        check_distortion(d, "radtan")
        object.__setattr__(self, "d", tuple(d))
        self._check_intrinsics()
        if self._max_angle is None:
            corners = np.array(
                [
                    [-0.5, -0.5],
                    [self.width - 0.5, -0.5],
                    [-0.5, self.height - 0.5],
                    [self.width - 0.5, self.height - 0.5],
                ]
            )
            rays, _ = pinhole_unproject(corners, self.fx, self.fy, self.cx, self.cy, self.d, math.pi)
            ang = float(np.max(np.arccos(np.clip(rays[:, 2], -1, 1))))
            object.__setattr__(self, "_max_angle", min(1.2 * ang, math.radians(89.0)))
        else:
            object.__setattr__(self, "_max_angle", float(min(self._max_angle, math.radians(89.9))))

    @classmethod
    def create(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        d: ArrayLike = (0.0, 0.0, 0.0, 0.0, 0.0),
        max_angle: float | None = None,
    ) -> Pinhole:
        """Constructor with a public ``max_angle`` keyword (radians)."""
        dd: Any = tuple(float(v) for v in np.asarray(d, dtype=np.float64).ravel())
        return cls(int(width), int(height), float(fx), float(fy), float(cx), float(cy), dd, _max_angle=max_angle)

    @classmethod
    def _distortion_fields(cls, distortion: Sequence[Any]) -> tuple[Any, ...]:
        return (tuple(float(v) for v in np.asarray(list(distortion) or (0, 0, 0, 0, 0), dtype=np.float64).ravel()),)

    @property
    def distortion(self) -> tuple[float, ...]:
        return tuple(self.d)

    def valid(self, points_cam: ArrayLike) -> Mask:
        p = points3(points_cam)
        return super().valid(p) & (p[:, 2] > EPS)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
        return pinhole_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.d)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``."""
        return pinhole_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.d, self.max_angle)

    def scaled(self, s: float) -> Pinhole:
        """The same camera for an image resized by ``s``; ``max_angle`` follows the new corners."""
        return replace(super().scaled(s), _max_angle=None)


__all__ = ["Pinhole", "pinhole_project", "pinhole_unproject", "radtan_distort"]
