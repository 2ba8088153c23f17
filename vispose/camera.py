"""Camera models: small frozen dataclasses over pure, vectorized numpy functions.

Conventions (docs/conventions.md):

* Points are in the OpenCV camera frame: x right, y down, z forward, metres; arrays ``(N, 3)``.
* Pixels are ``(N, 2)`` arrays ``(u, v)`` with pixel centres at integer coordinates (OpenCV).
* ``project`` returns pixels for every point (NaN-free where the maths allows) and ``valid``
  says which points the model can really image (in front of / inside the field of view);
  ``project_valid`` returns both.
* ``unproject`` returns unit rays ``(N, 3)``; ``unproject_valid`` adds the validity mask.

The Kannala-Brandt (equidistant) model is the one the fisheye lens of UWHandles follows:

    theta   = atan2(sqrt(x^2 + y^2), z)
    theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)
    u = fx theta_d x / r + cx,   v = fy theta_d y / r + cy,   r = sqrt(x^2 + y^2)

With k = 0 it is the paper's equidistant projection R = f theta (Eq. 1). The same formula is
written once more in GLSL (``shaders/camera.glsl``) and the tests compare the two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar, Protocol, TypeVar, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from vispose.errors import VisposeError

F64 = NDArray[np.float64]
Mask = NDArray[np.bool_]

_EPS = 1e-12


def _points3(points: ArrayLike) -> F64:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        p = p.reshape(-1, 3)
    return p


def _pixels2(pixels: ArrayLike) -> F64:
    p = np.asarray(pixels, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        p = p.reshape(-1, 2)
    return p


# ---------------------------------------------------------------------------------------------
# Kannala-Brandt / equidistant: pure functions
# ---------------------------------------------------------------------------------------------


def kb_distort_theta(theta: F64, k: tuple[float, float, float, float]) -> F64:
    """theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)."""
    t2 = theta * theta
    return theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))


def kb_distort_theta_derivative(theta: F64, k: tuple[float, float, float, float]) -> F64:
    """d theta_d / d theta = 1 + 3 k1 theta^2 + 5 k2 theta^4 + 7 k3 theta^6 + 9 k4 theta^8."""
    t2 = theta * theta
    return 1.0 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))


def kb_project(
    points_cam: ArrayLike,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    k: tuple[float, float, float, float],
) -> F64:
    """Project camera-frame points ``(N, 3)`` to pixels ``(N, 2)`` with Kannala-Brandt.

    Points on the optical axis map to the principal point; the zero vector maps to it too.
    """
    p = _points3(points_cam)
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
        scale[small] = 1.0 / np.where(np.abs(zs) > _EPS, zs, 1.0)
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
    k: tuple[float, float, float, float],
    max_angle: float,
    iterations: int = 20,
) -> tuple[F64, Mask]:
    """Unit rays ``(N, 3)`` and a validity mask for pixels ``(N, 2)``.

    Solves theta_d(theta) = |m| by Newton's method (m: the normalized pixel); valid where the
    solution converged and theta <= max_angle.
    """
    uv = _pixels2(pixels_uv)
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


def _kb_monotonic_limit(k: tuple[float, float, float, float]) -> float:
    """Smallest theta in (0, pi] where theta_d stops increasing (pi if it never does)."""
    thetas = np.linspace(0.0, math.pi, 20001)
    d = kb_distort_theta_derivative(thetas, k)
    bad = np.nonzero(d <= 0)[0]
    return float(thetas[bad[0] - 1]) if bad.size else math.pi


# ---------------------------------------------------------------------------------------------
# Pinhole with radial-tangential distortion: pure functions
# ---------------------------------------------------------------------------------------------


def radtan_distort(xn: F64, yn: F64, d: tuple[float, float, float, float, float]) -> tuple[F64, F64]:
    """Apply radtan (k1, k2, p1, p2, k3) to normalized coordinates."""
    k1, k2, p1, p2, k3 = d
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = xn * radial + 2 * p1 * xn * yn + p2 * (r2 + 2 * xn * xn)
    yd = yn * radial + p1 * (r2 + 2 * yn * yn) + 2 * p2 * xn * yn
    return xd, yd


def _radtan_jacobian(xn: F64, yn: F64, d: tuple[float, float, float, float, float]) -> tuple[F64, F64, F64, F64]:
    k1, k2, p1, p2, k3 = d
    r2 = xn * xn + yn * yn
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    dradial = k1 + r2 * (2 * k2 + r2 * 3 * k3)  # d radial / d r2
    dxx = radial + xn * dradial * 2 * xn + 2 * p1 * yn + p2 * 6 * xn
    dxy = xn * dradial * 2 * yn + 2 * p1 * xn + p2 * 2 * yn
    dyx = yn * dradial * 2 * xn + p1 * 2 * xn + 2 * p2 * yn
    dyy = radial + yn * dradial * 2 * yn + p1 * 6 * yn + 2 * p2 * xn
    return dxx, dxy, dyx, dyy


def pinhole_project(
    points_cam: ArrayLike,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    d: tuple[float, float, float, float, float],
) -> F64:
    """Project points ``(N, 3)`` to pixels ``(N, 2)`` through a pinhole with radtan distortion.

    Points with z <= 0 are projected through |z| (their pixels are meaningless; ``valid`` says so).
    """
    p = _points3(points_cam)
    z = np.where(np.abs(p[:, 2]) > _EPS, p[:, 2], _EPS)
    xn, yn = p[:, 0] / z, p[:, 1] / z
    xd, yd = radtan_distort(xn, yn, d)
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def pinhole_unproject(
    pixels_uv: ArrayLike,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    d: tuple[float, float, float, float, float],
    max_angle: float,
    iterations: int = 20,
) -> tuple[F64, Mask]:
    """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``: 2-D Newton on the radtan map."""
    uv = _pixels2(pixels_uv)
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


# ---------------------------------------------------------------------------------------------
# Camera classes
# ---------------------------------------------------------------------------------------------


@runtime_checkable
class CameraModel(Protocol):
    """What every camera model offers (see :class:`KannalaBrandt` and :class:`Pinhole`).

    The fields are read-only (the models are frozen dataclasses).
    """

    @property
    def width(self) -> int: ...

    @property
    def height(self) -> int: ...

    @property
    def fx(self) -> float: ...

    @property
    def fy(self) -> float: ...

    @property
    def cx(self) -> float: ...

    @property
    def cy(self) -> float: ...

    @property
    def model(self) -> str: ...

    @property
    def max_angle(self) -> float: ...

    @property
    def distortion(self) -> tuple[float, ...]: ...

    def project(self, points_cam: ArrayLike) -> F64: ...

    def valid(self, points_cam: ArrayLike) -> Mask: ...

    def project_valid(self, points_cam: ArrayLike) -> tuple[F64, Mask]: ...

    def unproject(self, pixels_uv: ArrayLike) -> F64: ...

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]: ...

    def scaled(self, s: float) -> CameraModel: ...

    def resized(self, width: int, height: int) -> CameraModel: ...

    def to_dict(self) -> dict[str, Any]: ...


_Cam = TypeVar("_Cam", bound="_CameraBase")


class _CameraBase:
    """Shared, model-independent behaviour (no flags: each subclass is one model)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    _max_angle: float | None
    model_name: ClassVar[str] = ""

    @property
    def model(self) -> str:
        return self.model_name

    @property
    def K(self) -> F64:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def resolution(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    @property
    def max_angle(self) -> float:
        """Largest angle (radians) between a ray and the optical axis the model images."""
        assert self._max_angle is not None
        return self._max_angle

    def _settle_max_angle(self, limit: float) -> None:
        """Set the field of view (in ``__post_init__``): the given ``max_angle`` within the
        model's own ``limit``, or the limit itself when none is given."""
        given = limit if self._max_angle is None else min(float(self._max_angle), limit)
        object.__setattr__(self, "_max_angle", float(given))

    def valid(self, points_cam: ArrayLike) -> Mask:
        """Which points ``(N, 3)`` lie inside the model's field of view (angle <= max_angle)."""
        p = _points3(points_cam)
        r = np.hypot(p[:, 0], p[:, 1])
        theta = np.arctan2(r, p[:, 2])
        nonzero = (r > 0) | (p[:, 2] > 0)
        return (theta <= self.max_angle) & nonzero & np.all(np.isfinite(p), axis=1)

    def project_valid(self, points_cam: ArrayLike) -> tuple[F64, Mask]:
        """Pixels ``(N, 2)`` and the validity mask ``(N,)``."""
        p = _points3(points_cam)
        return self.project(p), self.valid(p)  # type: ignore[attr-defined]

    def unproject(self, pixels_uv: ArrayLike) -> F64:
        """Unit rays ``(N, 3)`` through pixels ``(N, 2)``."""
        return self.unproject_valid(pixels_uv)[0]  # type: ignore[attr-defined]

    def in_image(self, pixels_uv: ArrayLike, margin: float = 0.0) -> Mask:
        """Which pixels fall inside the image (pixel centres at integers, edges at -0.5)."""
        uv = _pixels2(pixels_uv)
        return (
            (uv[:, 0] >= -0.5 - margin)
            & (uv[:, 1] >= -0.5 - margin)
            & (uv[:, 0] < self.width - 0.5 + margin)
            & (uv[:, 1] < self.height - 0.5 + margin)
        )

    def pixel_grid(self) -> F64:
        """All pixel centres ``(H*W, 2)`` in row-major order."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height))
        return np.stack([u.ravel(), v.ravel()], axis=1)

    def fov_deg(self) -> dict[str, float]:
        """Field of view in degrees: horizontal, vertical, diagonal (through the principal point)
        and the full cone ``2 * max_angle``; each limited by the image edges and max_angle."""
        w, h = self.width - 1.0, self.height - 1.0
        edges = {
            "horizontal": [(0.0, self.cy), (w, self.cy)],
            "vertical": [(self.cx, 0.0), (self.cx, h)],
            "diagonal": [(0.0, 0.0), (w, h)],
        }
        out: dict[str, float] = {}
        for name, (a, b) in edges.items():
            total = 0.0
            for uv in (a, b):
                ray, ok = self.unproject_valid(np.array([uv]))  # type: ignore[attr-defined]
                ang = float(np.arccos(np.clip(ray[0, 2], -1, 1))) if ok[0] else self.max_angle
                total += min(ang, self.max_angle)
            out[name] = math.degrees(total)
        out["max"] = math.degrees(2 * self.max_angle)
        return out

    def scaled(self: _Cam, s: float) -> _Cam:
        """The same lens for an image resized by ``s`` (cx' = s (cx + 0.5) - 0.5)."""
        return self._rescaled(int(round(self.width * s)), int(round(self.height * s)), s, s)

    def resized(self: _Cam, width: int, height: int) -> _Cam:
        """The same lens for the image resized to ``width`` x ``height`` (each axis by its own
        factor, e.g. a viewport; the field of view is kept as it is)."""
        if (width, height) == (self.width, self.height):
            return self
        return self._rescaled(int(width), int(height), width / self.width, height / self.height, self.max_angle)

    def _rescaled(self: _Cam, width: int, height: int, sx: float, sy: float, max_angle: float | None = None) -> _Cam:
        kept = {} if max_angle is None else {"_max_angle": float(max_angle)}
        return replace(
            self,  # type: ignore[type-var]
            **kept,
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=_scale_principal(self.cx, sx),
            cy=_scale_principal(self.cy, sy),
        )

    def to_dict(self) -> dict[str, Any]:
        """The form stored in project and COCO files (see :func:`camera_from_dict`)."""
        return {
            "model": self.model,
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": list(self.distortion),  # type: ignore[attr-defined]
            "max_angle": self.max_angle,
        }

    def with_max_angle(self: _Cam, max_angle: float) -> _Cam:
        """A copy imaging up to ``max_angle`` radians off axis."""
        return replace(self, _max_angle=float(max_angle))  # type: ignore[type-var]


def _scale_principal(c: float, s: float) -> float:
    """Principal point after resizing an image by s (pixel centres at integers)."""
    return s * (c + 0.5) - 0.5


@dataclass(frozen=True)
class KannalaBrandt(_CameraBase):
    """Kannala-Brandt / equidistant fisheye (Kalibr ``pinhole-equi``, OpenCV ``cv2.fisheye``).

    ``k`` are k1..k4; ``max_angle`` (radians) is the largest imaged angle off the optical axis
    (default: where theta_d stops increasing, at most pi; set it from the lens's field of view).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    _max_angle: float | None = field(default=None, repr=False)
    model_name: ClassVar[str] = "kannala_brandt"

    def __post_init__(self) -> None:
        k = tuple(float(v) for v in self.k)
        if len(k) != 4:
            raise VisposeError(f"Kannala-Brandt needs 4 distortion coefficients, got {len(k)}")
        _check_distortion(k, "Kannala-Brandt")
        object.__setattr__(self, "k", k)
        _check_intrinsics(self)
        self._settle_max_angle(_kb_monotonic_limit(k))  # type: ignore[arg-type]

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
        kk = tuple(float(v) for v in np.asarray(k, dtype=np.float64).ravel())
        return cls(int(width), int(height), float(fx), float(fy), float(cx), float(cy), kk, max_angle)  # type: ignore[arg-type]

    @property
    def distortion(self) -> tuple[float, ...]:
        return tuple(self.k)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)`` (Eq. 1 with distortion)."""
        return kb_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.k)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)`` (Newton on theta_d)."""
        return kb_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.k, self.max_angle)


@dataclass(frozen=True)
class Pinhole(_CameraBase):
    """Pinhole camera with optional radial-tangential distortion ``(k1, k2, p1, p2, k3)``.

    ``max_angle`` defaults to 1.2 x the angle of the farthest image corner, below 89 degrees.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    d: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    _max_angle: float | None = field(default=None, repr=False)
    model_name: ClassVar[str] = "pinhole"

    def __post_init__(self) -> None:
        d = [float(v) for v in self.d]
        if len(d) == 4:
            d.append(0.0)
        if len(d) != 5:
            raise VisposeError(f"radtan distortion needs 4 or 5 coefficients, got {len(d)}")
        _check_distortion(tuple(d), "radtan")
        object.__setattr__(self, "d", tuple(d))
        _check_intrinsics(self)
        if self._max_angle is None:
            corners = np.array(
                [
                    [-0.5, -0.5],
                    [self.width - 0.5, -0.5],
                    [-0.5, self.height - 0.5],
                    [self.width - 0.5, self.height - 0.5],
                ]
            )
            rays, _ = pinhole_unproject(corners, self.fx, self.fy, self.cx, self.cy, self.d, math.pi)  # type: ignore[arg-type]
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
        dd = tuple(float(v) for v in np.asarray(d, dtype=np.float64).ravel())
        return cls(int(width), int(height), float(fx), float(fy), float(cx), float(cy), dd, max_angle)  # type: ignore[arg-type]

    @property
    def distortion(self) -> tuple[float, ...]:
        return tuple(self.d)

    def valid(self, points_cam: ArrayLike) -> Mask:
        p = _points3(points_cam)
        return super().valid(p) & (p[:, 2] > _EPS)

    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""
        return pinhole_project(points_cam, self.fx, self.fy, self.cx, self.cy, self.d)

    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity for pixels ``(N, 2)``."""
        return pinhole_unproject(pixels_uv, self.fx, self.fy, self.cx, self.cy, self.d, self.max_angle)

    def scaled(self, s: float) -> Pinhole:
        """The same camera for an image resized by ``s``; ``max_angle`` follows the new corners."""
        return replace(super().scaled(s), _max_angle=None)


#: Largest magnitude accepted for a distortion coefficient (real lenses stay below ~10).
MAX_DISTORTION = 1e3


def _check_distortion(coefficients: tuple[float, ...], model: str) -> None:
    for i, c in enumerate(coefficients):
        if not math.isfinite(c) or abs(c) > MAX_DISTORTION:
            raise VisposeError(
                f"{model} distortion coefficient {i + 1} is {c:g}, outside +-{MAX_DISTORTION:g}",
                hint="check the calibration file's distortion values",
            )


def _check_intrinsics(cam: Any) -> None:
    vals = [cam.fx, cam.fy, cam.cx, cam.cy]
    if not all(math.isfinite(v) for v in vals):
        raise VisposeError("camera intrinsics contain NaN or infinite values")
    if cam.fx <= 0 or cam.fy <= 0:
        raise VisposeError(f"focal lengths must be positive, got fx={cam.fx}, fy={cam.fy}")
    if int(cam.width) <= 0 or int(cam.height) <= 0:
        raise VisposeError(f"resolution must be positive, got {cam.width}x{cam.height}")
    object.__setattr__(cam, "width", int(cam.width))
    object.__setattr__(cam, "height", int(cam.height))
    for name in ("fx", "fy", "cx", "cy"):
        object.__setattr__(cam, name, float(getattr(cam, name)))


def camera_from_dict(data: dict[str, Any]) -> KannalaBrandt | Pinhole:
    """Inverse of ``to_dict`` (the form stored in project and COCO files)."""
    try:
        model = data["model"]
        args = (data["width"], data["height"], data["fx"], data["fy"], data["cx"], data["cy"])
        dist = list(data.get("distortion") or [])
        max_angle = data.get("max_angle")
    except (KeyError, TypeError) as exc:
        raise VisposeError(f"camera entry lacks key {exc}", key=str(exc).strip("'")) from None
    try:
        return _camera_from_parts(model, args, dist, max_angle)
    except (TypeError, ValueError) as exc:
        raise VisposeError(f"camera entry has a bad value ({exc})", hint="numbers expected") from None


def _camera_from_parts(model: Any, args: tuple[Any, ...], dist: list[Any], max_angle: Any) -> KannalaBrandt | Pinhole:
    w, h, fx, fy, cx, cy = args
    if model == KannalaBrandt.model_name:
        return KannalaBrandt.create(w, h, fx, fy, cx, cy, k=dist or (0, 0, 0, 0), max_angle=max_angle)
    if model == Pinhole.model_name:
        return Pinhole.create(w, h, fx, fy, cx, cy, d=dist or (0, 0, 0, 0, 0), max_angle=max_angle)
    from vispose.camera_unified import EUCM, DoubleSphere  # the unified-family extras

    for cls in (DoubleSphere, EUCM):
        if model == cls.model_name:
            if len(dist) != 2:
                raise VisposeError(f"{model} needs 2 distortion values, got {len(dist)}", key="distortion")
            return cls.create(w, h, fx, fy, cx, cy, dist[0], dist[1], max_angle=max_angle)  # type: ignore[return-value]
    raise VisposeError(f"unknown camera model {model!r}", hint="use kannala_brandt, pinhole, double_sphere or eucm")


#: The real UWHandles fisheye calibration (FLIR BFLY-PGE-50S5C-C, Fujinon FE185C086HA-1, 185 deg).
UWHANDLES_CAMERA = KannalaBrandt.create(
    2448,
    2048,
    774.6627461537468,
    774.1214804539792,
    1267.7055513150954,
    1022.3025892365833,
    k=(0.022682618925693204, -0.013448370474255832, 0.012960982396480837, -0.004177874023139853),
    max_angle=math.radians(92.5),
)


__all__ = [
    "UWHANDLES_CAMERA",
    "CameraModel",
    "KannalaBrandt",
    "Pinhole",
    "camera_from_dict",
    "kb_distort_theta",
    "kb_project",
    "kb_unproject",
    "pinhole_project",
    "pinhole_unproject",
    "radtan_distort",
]
