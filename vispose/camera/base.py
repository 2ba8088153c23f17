"""What every camera model shares: the fields, the checks, and the model-independent methods.

Conventions (docs/conventions.md):

* Points are in the OpenCV camera frame: x right, y down, z forward, metres; arrays ``(N, 3)``.
* Pixels are ``(N, 2)`` arrays ``(u, v)`` with pixel centres at integer coordinates (OpenCV).
* ``project`` returns pixels for every point (NaN-free where the maths allows) and ``valid``
  says which points the model can really image (in front of / inside the field of view);
  ``project_valid`` returns both.
* ``unproject`` returns unit rays ``(N, 3)``; ``unproject_valid`` adds the validity mask.

Each model is a frozen dataclass deriving from :class:`CameraBase` and names its
:class:`CameraKind`; :mod:`vispose.camera.registry` maps kinds to classes.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import ArrayLike

from vispose.errors import VisposeError
from vispose.typing import F64, Mask

EPS = 1e-12

#: Largest magnitude accepted for a distortion coefficient (real lenses stay below ~10).
MAX_DISTORTION = 1e3


class CameraKind(str, Enum):
    """The camera models, by the name stored in project, COCO and camera JSON files (``model``)."""

    KANNALA_BRANDT = "kannala_brandt"
    PINHOLE = "pinhole"
    DOUBLE_SPHERE = "double_sphere"
    EUCM = "eucm"


#: Largest focal length or principal point coordinate a calibration may give (pixels).
MAX_INTRINSIC_PX = 1e6


def _check_resolution(width: Any, height: Any) -> None:
    """Whole positive numbers, within :data:`vispose.sequence.MAX_IMAGE_PIXELS` together (a
    calibration of 100000 x 100000 would make every image-sized buffer 10 gigapixels)."""
    from vispose.sequence import MAX_IMAGE_PIXELS

    if any(not math.isfinite(v) or v != int(v) for v in (float(width), float(height))):
        raise VisposeError(f"resolution must be whole numbers of pixels, got {width}x{height}")
    if int(width) <= 0 or int(height) <= 0:
        raise VisposeError(f"resolution must be positive, got {width}x{height}")
    if int(width) * int(height) > MAX_IMAGE_PIXELS:
        raise VisposeError(
            f"resolution {int(width)}x{int(height)} is more than {MAX_IMAGE_PIXELS / 1e6:.0f} megapixels",
            hint="check the calibration's resolution (width, height in pixels)",
        )


def _as_rows(values: ArrayLike, width: int, what: str) -> F64:
    """``values`` as float rows ``(N, width)``: an ``(N, width)`` array, one row ``(width,)``,
    or ``(..., width)`` with the leading axes flattened; an empty input gives ``(0, width)``.
    Anything else raises a :class:`ValueError` naming the shape (never a silent reshape)."""
    a = np.asarray(values, dtype=np.float64)
    if a.ndim == 2 and a.shape[1] == width:
        return a
    if a.size == 0:
        return a.reshape(0, width)
    if a.ndim >= 1 and a.shape[-1] == width:
        return a.reshape(-1, width)
    raise ValueError(f"{what} must be an (N, {width}) array (or one ({width},) row), got shape {a.shape}")


def points3(points_cam: ArrayLike) -> F64:
    """Camera-frame points as an ``(N, 3)`` float array (see :func:`_as_rows`)."""
    return _as_rows(points_cam, 3, "camera-frame points")


def pixels2(pixels_uv: ArrayLike) -> F64:
    """Pixels as an ``(N, 2)`` float array (see :func:`_as_rows`)."""
    return _as_rows(pixels_uv, 2, "pixels (u, v)")


def check_distortion(coefficients: Sequence[float], model: str) -> None:
    """Refuse NaN, infinite or absurdly large distortion coefficients."""
    for i, c in enumerate(coefficients):
        if not math.isfinite(c) or abs(c) > MAX_DISTORTION:
            raise VisposeError(
                f"{model} distortion coefficient {i + 1} is {c:g}, outside +-{MAX_DISTORTION:g}",
                hint="check the calibration file's distortion values",
            )


def scale_principal(c: float, s: float) -> float:
    """Principal point after resizing an image by s (pixel centres at integers)."""
    return s * (c + 0.5) - 0.5


_Cam = TypeVar("_Cam", bound="CameraBase")


@dataclass(frozen=True)
class CameraBase(ABC):
    """Shared, model-independent behaviour (no flags: each subclass is one model).

    ``max_angle`` (radians, the largest imaged angle off the optical axis) is stored in the
    keyword-only ``_max_angle``; ``None`` means the model's own default, settled in
    ``__post_init__``. Build cameras with each model's ``create`` (public ``max_angle`` keyword).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    _max_angle: float | None = field(default=None, repr=False, kw_only=True)
    kind: ClassVar[CameraKind]
    #: names of the values of :attr:`distortion`, in order (e.g. ``k1..k4``)
    distortion_names: ClassVar[tuple[str, ...]]
    #: where ``max_angle`` comes from when no file gives it, in words (``vispose camera-info``)
    max_angle_rule: ClassVar[str]

    # -- what each model provides ---------------------------------------------------------

    @property
    @abstractmethod
    def distortion(self) -> tuple[float, ...]:
        """The model's parameters beyond fx, fy, cx, cy (see :attr:`distortion_names`)."""

    @abstractmethod
    def project(self, points_cam: ArrayLike) -> F64:
        """Pixels ``(N, 2)`` of camera-frame points ``(N, 3)``."""

    @abstractmethod
    def unproject_valid(self, pixels_uv: ArrayLike) -> tuple[F64, Mask]:
        """Unit rays ``(N, 3)`` and validity ``(N,)`` for pixels ``(N, 2)``."""

    @classmethod
    @abstractmethod
    def _distortion_fields(cls, distortion: Sequence[Any]) -> tuple[Any, ...]:
        """The model's dataclass fields after ``cy`` for the values ``distortion`` (in the order
        of :attr:`distortion_names`; empty: no distortion where the model has a neutral value)."""

    @classmethod
    def from_distortion(
        cls: type[_Cam],
        width: int,
        height: int,
        fx: float,
        fy: float,
        cx: float,
        cy: float,
        distortion: Sequence[Any],
        max_angle: float | None = None,
    ) -> _Cam:
        """The camera whose :attr:`distortion` is ``distortion`` (empty: no distortion where the
        model has a neutral value); the inverse of :meth:`to_dict`'s fields."""
        fields = cls._distortion_fields(distortion)
        return cls(int(width), int(height), float(fx), float(fy), float(cx), float(cy), *fields, _max_angle=max_angle)

    # -- shared ---------------------------------------------------------------------------

    @property
    def model(self) -> str:
        """The model's name (``kind.value``): kannala_brandt, pinhole, double_sphere or eucm."""
        return self.kind.value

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

    def _check_intrinsics(self) -> None:
        """Refuse bad intrinsics and store them as int / float (in ``__post_init__``)."""
        vals = [self.fx, self.fy, self.cx, self.cy]
        if any(isinstance(v, bool) for v in [*vals, self.width, self.height]):
            raise VisposeError("camera intrinsics and resolution must be numbers, not true/false")
        if not all(math.isfinite(v) for v in vals):
            raise VisposeError("camera intrinsics contain NaN or infinite values")
        if self.fx <= 0 or self.fy <= 0:
            raise VisposeError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")
        if max(abs(v) for v in vals) > MAX_INTRINSIC_PX:
            raise VisposeError(f"camera intrinsics beyond {MAX_INTRINSIC_PX:g} px: fx, fy, cx, cy = {vals}")
        _check_resolution(self.width, self.height)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def _settle_max_angle(self, limit: float, default: float | None = None) -> None:
        """Set the field of view (in ``__post_init__``): the given ``max_angle`` within the
        model's own ``limit``, or ``default`` (at most ``limit``; the limit itself when ``None``)
        when none is given."""
        if self._max_angle is None:
            given = limit if default is None else min(default, limit)
        else:
            given = min(float(self._max_angle), limit)
        object.__setattr__(self, "_max_angle", float(given))

    def image_angles(self) -> dict[str, float]:
        """Angles off axis (radians) of the image's edges, through the principal point (``left``,
        ``right``, ``top``, ``bottom``) and of its farthest corner (``corners``); ``max_angle``
        where the ray lies beyond the field of view. What the image shows."""
        w, h = self.width - 0.5, self.height - 0.5
        uv = np.array(
            [[-0.5, self.cy], [w, self.cy], [self.cx, -0.5], [self.cx, h], [-0.5, -0.5], [w, -0.5], [-0.5, h], [w, h]]
        )
        rays, ok = self.unproject_valid(uv)
        ang = np.where(ok, np.arccos(np.clip(rays[:, 2], -1.0, 1.0)), self.max_angle)
        ang = np.minimum(ang, self.max_angle)
        names = ("left", "right", "top", "bottom")
        return {**{n: float(a) for n, a in zip(names, ang[:4])}, "corners": float(np.max(ang[4:]))}

    def corner_radius(self) -> float:
        """Largest normalized radius ``|((u - cx) / fx, (v - cy) / fy)|`` of the image's corners
        (pixel edges at -0.5 and size - 0.5): how far off axis the image reaches."""
        us = np.array([-0.5, self.width - 0.5]) - self.cx
        vs = np.array([-0.5, self.height - 0.5]) - self.cy
        return float(np.max(np.hypot(us[:, None] / self.fx, vs[None, :] / self.fy)))

    def valid(self, points_cam: ArrayLike) -> Mask:
        """Which points ``(N, 3)`` lie inside the model's field of view (angle <= max_angle)."""
        p = points3(points_cam)
        r = np.hypot(p[:, 0], p[:, 1])
        theta = np.arctan2(r, p[:, 2])
        nonzero = (r > 0) | (p[:, 2] > 0)
        return (theta <= self.max_angle) & nonzero & np.all(np.isfinite(p), axis=1)

    def project_valid(self, points_cam: ArrayLike) -> tuple[F64, Mask]:
        """Pixels ``(N, 2)`` and the validity mask ``(N,)``."""
        p = points3(points_cam)
        return self.project(p), self.valid(p)

    def unproject(self, pixels_uv: ArrayLike) -> F64:
        """Unit rays ``(N, 3)`` through pixels ``(N, 2)``."""
        return self.unproject_valid(pixels_uv)[0]

    def in_image(self, pixels_uv: ArrayLike, margin: float = 0.0) -> Mask:
        """Which pixels fall inside the image (pixel centres at integers, edges at -0.5)."""
        uv = pixels2(pixels_uv)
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
            self,
            **kept,
            width=width,
            height=height,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=scale_principal(self.cx, sx),
            cy=scale_principal(self.cy, sy),
        )

    def to_dict(self) -> dict[str, Any]:
        """The form stored in project and COCO files (see :func:`vispose.camera.camera_from_dict`)."""
        return {
            "model": self.model,
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "distortion": list(self.distortion),
            "max_angle": self.max_angle,
        }

    def with_max_angle(self: _Cam, max_angle: float) -> _Cam:
        """A copy imaging up to ``max_angle`` radians off axis."""
        return replace(self, _max_angle=float(max_angle))

    def with_default_max_angle(self: _Cam) -> _Cam:
        """A copy with the model's own default field of view (as when no ``max_angle`` is given)."""
        return replace(self, _max_angle=None)


__all__ = [
    "MAX_DISTORTION",
    "CameraBase",
    "CameraKind",
    "check_distortion",
    "pixels2",
    "points3",
    "scale_principal",
]
