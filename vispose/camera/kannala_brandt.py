"""Kannala-Brandt / equidistant fisheye: the lens model of UWHandles.

    theta   = atan2(sqrt(x^2 + y^2), z)
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    u = fx theta_d x / r + cx,   v = fy theta_d y / r + cy,   r = sqrt(x^2 + y^2)

With k = 0 it is the paper's equidistant projection R = f theta (Eq. 1). The same formula is
written once more in GLSL (``shaders/camera.glsl``) and once in torch
(``uwhandles/train/sampling.py``); the tests compare them (docs/conventions.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike

from vispose.camera.base import EPS, CameraBase, CameraKind, check_distortion, pixels2, points3
from vispose.errors import VisposeError
from vispose.typing import F64, Mask

KB4 = tuple[float, float, float, float]


def kb_distort_theta(theta: F64, k: KB4) -> F64:
    """theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)."""
    t2 = theta * theta
    return theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


def kb_distort_theta_derivative(theta: F64, k: KB4) -> F64:
    """d theta_d / d theta = 1 + 3 k1 theta^2 + 5 k2 theta^4 + 7 k3 theta^6 + 9 k4 theta^8."""
    t2 = theta * theta
    return 1.0 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))


def kb_project(points_cam: ArrayLike, fx: float, fy: float, cx: float, cy: float, k: KB4) -> F64:
    """Project camera-frame points ``(N, 3)`` to pixels ``(N, 2)`` with Kannala-Brandt.

    Points on the optical axis map to the principal point; the zero vector maps to it too.
    """
    p = points3(points_cam)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    r = np.sqrt(x * x + y * y)  # not np.hypot: 7x slower, and camera coordinates never overflow
    theta = np.arctan2(r, z)
    scale = kb_distort_theta(theta, k)
    # theta_d / r, with its limit 1/z (times the distortion factor 1) on the axis
    small = r < 1e-9 * np.abs(z)
    small |= r == 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        scale /= r
    if small.any():
        zs = z[small]
        scale[small] = 1.0 / np.where(np.abs(zs) > EPS, zs, 1.0)
    out = np.empty((p.shape[0], 2))
    for j, (coord, f, c) in enumerate(((x, fx, cx), (y, fy, cy))):  # column-wise: fast inner loops
        col = out[:, j]
        np.multiply(coord, scale, out=col)
        col *= f
        col += c
    return out


def kb_unproject(
    pixels_uv: ArrayLike,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    k: KB4,
    max_angle: float,
    iterations: int = 20,
) -> tuple[F64, Mask]:
    """Unit rays ``(N, 3)`` and a validity mask for pixels ``(N, 2)``.

    Solves theta_d(theta) = |m| by Newton's method (m: the normalized pixel); valid where the
    solution converged and theta <= max_angle.
    """
    uv = pixels2(pixels_uv)
    mx = (uv[:, 0] - cx) / fx
    my = (uv[:, 1] - cy) / fy
    theta_d = np.hypot(mx, my)
    theta = theta_d.copy()
    for _ in range(iterations):
        f = kb_distort_theta(theta, k) - theta_d
        df = kb_distort_theta_derivative(theta, k)
        df = np.where(np.abs(df) < 1e-9, 1e-9, df)
        step = f / df
        theta = theta - step
        theta = np.clip(theta, 0.0, math.pi)
        if np.all(np.abs(step) < 1e-14):
            break
    residual = np.abs(kb_distort_theta(theta, k) - theta_d)
    valid = (residual < 1e-9) & (theta <= max_angle) & np.isfinite(theta)
    small = theta_d < 1e-15
    s = np.where(small, 0.0, np.sin(theta) / np.where(small, 1.0, theta_d))
    rays = np.stack([mx * s, my * s, np.cos(theta)], axis=1)
    rays[small] = (0.0, 0.0, 1.0)
    return rays, valid


#: The automatic field of view reaches this much (relative radius) beyond the image's corners.
IMAGE_MARGIN = 0.05
#: ... and never quite the back of the sphere (sin theta must stay away from 0 there).
MAX_AUTO_ANGLE = math.pi - math.radians(1.0)


def kb_angle_of_radius(radius: float, k: KB4, limit: float) -> float:
    """The angle theta in (0, ``limit``] with theta_d(theta) = ``radius`` (theta_d increases up to
    ``limit``), or ``limit`` when theta_d never gets that far."""
    thetas = np.linspace(0.0, limit, 4001)
    d = kb_distort_theta(thetas, k)
    if d[-1] <= radius:
        return float(limit)
    i = int(np.searchsorted(d, radius))
    lo, hi = float(thetas[i - 1]), float(thetas[i])
    for _ in range(50):  # bisection to machine precision
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if float(kb_distort_theta(np.array([mid]), k)[0]) < radius else (lo, mid)
    return hi


def kb_monotonic_limit(k: KB4) -> float:
    """Smallest theta in (0, pi] where theta_d stops increasing (pi if it never does)."""
    thetas = np.linspace(0.0, math.pi, 20001)
    d = kb_distort_theta_derivative(thetas, k)
    bad = np.nonzero(d <= 0)[0]
    return float(thetas[bad[0] - 1]) if bad.size else math.pi


@dataclass(frozen=True)
class KannalaBrandt(CameraBase):
    """Kannala-Brandt / equidistant fisheye (Kalibr ``pinhole-equi``, OpenCV ``cv2.fisheye``).

    ``k`` are k1..k4; ``max_angle`` (radians) is the largest imaged angle off the optical axis.
    Given, it is kept up to where theta_d stops increasing (the model's monotonic limit). By
    default it is what the image can show: the angle that lands :data:`IMAGE_MARGIN` beyond the
    image's farthest corner, within the monotonic limit and below :data:`MAX_AUTO_ANGLE`. (Many
    calibrations' theta_d keeps rising to 180 degrees; the image of a T265 reaches ~120 degrees.)
    """

    k: KB4 = (0.0, 0.0, 0.0, 0.0)
    kind: ClassVar[CameraKind] = CameraKind.KANNALA_BRANDT
    distortion_names: ClassVar[tuple[str, ...]] = ("k1", "k2", "k3", "k4")
    max_angle_rule: ClassVar[str] = "5 % beyond the frame's farthest corner, within the model's monotonic range"

    def __post_init__(self) -> None:
        k = tuple(float(v) for v in self.k)
        if len(k) != 4:
            raise VisposeError(f"Kannala-Brandt needs 4 distortion coefficients, got {len(k)}")
        check_distortion(k, "Kannala-Brandt")
        object.__setattr__(self, "k", k)
        self._check_intrinsics()
        limit = kb_monotonic_limit(self.k)
        shown = kb_angle_of_radius(self.corner_radius() * (1.0 + IMAGE_MARGIN), self.k, min(limit, MAX_AUTO_ANGLE))
        self._settle_max_angle(limit, shown)

    @classmethod
    def create(
        cls,
        width: int,
        height: int,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        k: ArrayLike = (0.0, 0.0, 0.0, 0.0),
        max_angle: float | None = None,
    ) -> KannalaBrandt:
        """Constructor with a public ``max_angle`` keyword (radians)."""
        kk: Any = tuple(float(v) for v in np.asarray(k, dtype=np.float64).ravel())
        return cls(int(width), int(height), float(fx), float(fy), float(cx), float(cy), kk, _max_angle=max_angle)

    @classmethod
    def _distortion_fields(cls, distortion: Sequence[Any]) -> tuple[Any, ...]:
        return (tuple(float(v) for v in np.asarray(list(distortion) or (0, 0, 0, 0), dtype=np.float64).ravel()),)

    @property
    def distortion(self) -> tuple[float, ...]:
        return tuple(self.k)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` (Eq. 1 with distortion)."""
        return kb_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.k)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)`` (Newton on theta_d)."""
        return kb_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.k, self.max_angle)


__all__ = ["KannalaBrandt", "kb_distort_theta", "kb_distort_theta_derivative", "kb_project", "kb_unproject"]
