"""The field of view a calibration gives: the angles off axis of what the image shows, bounded by
what the lens images according to the calibration, and a warning where that is unreliable.

The image's edges and corners are not what a fisheye shows: its image circle may lie inside the
frame (the corners, or the sides, are black), and a fitted projection says nothing trustworthy
there. Along each direction from the principal point (toward an image edge or corner) the
projection's radius ``r(theta)`` is traced through the model's own ``project`` (so one rule holds
for every model), and the lens is taken to image up to the first angle where

* ``theta`` reaches the camera's ``max_angle`` (the model's range, or the file's value);
* ``r`` stops increasing (the projection is no longer one-to-one);
* its slope ``dr/dtheta``, after falling 10 % below its largest value, rises again: no lens
  projection turns so (equidistant, equisolid, orthographic and stereographic slopes are
  constant, falling or rising throughout), a polynomial fitted up to the image circle does just
  past it (the Kannala-Brandt ``k4 theta^9`` term);
* a 1 % error in the radius moves the angle by more than :data:`MAX_SENSITIVITY_DEG` (the
  slope is so flat that the calibration no longer fixes the angle: one RealSense T265
  calibration gives 113 degrees at the image's left edge, another of the same lens 90).

An edge beyond that angle's radius lies outside the imaged circle: its angle is that bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from vispose.typing import F64

if TYPE_CHECKING:
    from vispose.camera.base import CameraBase

#: A 1 % error in the radius may move the angle by at most this much (degrees) where the field of
#: view is read (an equidistant lens at 90 degrees: 0.9; equisolid at 120: 2.0).
MAX_SENSITIVITY_DEG = 2.0
#: The slope must have fallen this much below its largest value before a rise counts as a turn.
TURN_DROP = 0.1
_SAMPLES = 4001

#: why the imaged range ends, in words
BOUNDS = {
    "max_angle": "the camera's max_angle",
    "monotonic": "where its radius stops increasing",
    "turn": "where its slope turns up again, as a fitted polynomial does past its data",
    "flat": f"where a 1 % error in its radius moves the angle over {MAX_SENSITIVITY_DEG:g} deg",
}


@dataclass(frozen=True)
class _Trace:
    """The radius ``rho`` (px, along the direction toward one pixel) of rays at angles ``theta``
    (rad) up to index ``end`` (what the lens images), ``bound`` why it ends there (a BOUNDS key),
    and ``target``, the pixel's distance from the principal point along that direction."""

    theta: F64
    rho: F64
    slope: F64
    end: int
    bound: str
    poly_end: int  # the end without the "flat" bound: what the projection alone allows
    target: float

    def angle(self, end: int | None = None) -> tuple[float, bool]:
        """The pixel's angle off axis, within ``end``; and whether it lies beyond the imaged circle."""
        e = self.end if end is None else end
        if self.target <= self.rho[e]:
            return float(np.interp(self.target, self.rho[: e + 1], self.theta[: e + 1])), False
        return float(self.theta[e]), True


def _first(mask: np.ndarray, default: int) -> int:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else default


def _trace(camera: CameraBase, uv: tuple[float, float]) -> _Trace:
    """:class:`_Trace` toward pixel ``uv``."""
    dn = np.array([(uv[0] - camera.cx) / camera.fx, (uv[1] - camera.cy) / camera.fy])
    norm = float(np.hypot(*dn))
    dn = dn / norm if norm > 0 else np.array([1.0, 0.0])
    e = np.array([camera.fx * dn[0], camera.fy * dn[1]])
    e /= np.linalg.norm(e)
    theta = np.linspace(0.0, min(camera.max_angle, math.pi - 1e-6), _SAMPLES)
    rays = np.stack([np.sin(theta) * dn[0], np.sin(theta) * dn[1], np.cos(theta)], axis=1)
    with np.errstate(all="ignore"):
        uvs = camera.project(rays)
        rho = (uvs[:, 0] - camera.cx) * e[0] + (uvs[:, 1] - camera.cy) * e[1]
        slope = np.gradient(rho, theta)
        sens = np.degrees(0.01 * rho / slope)
    last = len(theta) - 1
    bad = ~np.isfinite(rho) | ~np.isfinite(slope)
    ends = {"max_angle": last, "monotonic": max(_first(bad | (slope <= 0), last + 1) - 1, 1)}
    peak = np.maximum.accumulate(np.where(np.isfinite(slope), slope, 0.0))
    fallen = _first(slope < (1.0 - TURN_DROP) * peak, last)
    rising = np.flatnonzero(np.diff(slope[fallen:]) > 0)
    ends["turn"] = fallen + int(rising[0]) if rising.size else last
    poly_bound = min(ends, key=lambda k: ends[k])
    ends["flat"] = max(_first(~(sens <= MAX_SENSITIVITY_DEG), last + 1) - 1, 1)
    bound = min(ends, key=lambda k: ends[k])
    target = float((uv[0] - camera.cx) * e[0] + (uv[1] - camera.cy) * e[1])
    return _Trace(theta, rho, slope, ends[bound], bound, ends[poly_bound], max(target, 0.0))


@dataclass(frozen=True)
class FieldOfView:
    """What a calibration's image shows (degrees): ``off_axis`` at the image's ``left``,
    ``right``, ``top``, ``bottom`` edges (through the principal point) and its farthest
    ``corners``; ``horizontal``, ``vertical`` and ``diagonal`` (top-left to bottom-right corner)
    sums of two of them; ``imaged_deg`` how far off axis the lens images by the calibration and
    ``bound`` why there (a :data:`BOUNDS` key); ``beyond``, the edges and corners outside that
    circle; ``notes`` and ``warnings`` in words."""

    off_axis: dict[str, float]
    horizontal: float
    vertical: float
    diagonal: float
    imaged_deg: float
    bound: str
    beyond: tuple[str, ...]
    notes: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def fov_deg(self, camera: CameraBase) -> dict[str, float]:
        """``horizontal``, ``vertical``, ``diagonal`` and the full cone ``max`` (2 x ``max_angle``)."""
        return {
            "horizontal": self.horizontal,
            "vertical": self.vertical,
            "diagonal": self.diagonal,
            "max": math.degrees(2 * camera.max_angle),
        }

    def as_dict(self) -> dict[str, Any]:
        return {
            "horizontal": self.horizontal,
            "vertical": self.vertical,
            "diagonal": self.diagonal,
            "off_axis": dict(self.off_axis),
            "imaged_deg": self.imaged_deg,
            "imaged_bound": self.bound,
            "beyond_imaged_circle": list(self.beyond),
            "notes": list(self.notes),
            "warnings": list(self.warnings),
        }


def field_of_view(camera: CameraBase) -> FieldOfView:
    """The :class:`FieldOfView` of ``camera`` (any model; see the module docstring)."""
    w, h = camera.width - 0.5, camera.height - 0.5
    targets = {
        "left": (-0.5, camera.cy),
        "right": (w, camera.cy),
        "top": (camera.cx, -0.5),
        "bottom": (camera.cx, h),
        "top-left": (-0.5, -0.5),
        "top-right": (w, -0.5),
        "bottom-left": (-0.5, h),
        "bottom-right": (w, h),
    }
    traces = {name: _trace(camera, uv) for name, uv in targets.items()}
    angles = {name: t.angle() for name, t in traces.items()}
    deg = {name: math.degrees(a) for name, (a, _) in angles.items()}
    off = {k: deg[k] for k in ("left", "right", "top", "bottom")}
    corners = ("top-left", "top-right", "bottom-left", "bottom-right")
    off["corners"] = max(deg[c] for c in corners)
    first = traces["left"]
    fov = FieldOfView(
        off,
        deg["left"] + deg["right"],
        deg["top"] + deg["bottom"],
        deg["top-left"] + deg["bottom-right"],
        math.degrees(first.theta[first.end]),
        first.bound,
        tuple(name for name, (_, out) in angles.items() if out),
    )
    _explain(fov, traces)
    return fov


def _explain(fov: FieldOfView, traces: dict[str, _Trace]) -> None:
    """Fill ``fov``'s notes and warnings."""
    if fov.beyond:
        t = traces[fov.beyond[0]]
        edges = [n for n in fov.beyond if "-" not in n]
        corners = len(fov.beyond) - len(edges)
        parts = ([f"{', '.join(edges)} edge{'s' if len(edges) > 1 else ''}"] if edges else []) + (
            [f"{corners} corner{'s' if corners > 1 else ''}"] if corners else []
        )
        fov.notes.append(
            f"the calibration images up to {fov.imaged_deg:.1f} deg off axis ({BOUNDS[fov.bound]}), a circle of "
            f"{t.rho[t.end]:.0f} px radius: the image's {' and '.join(parts)} lie outside it"
        )
    flat = [name for name in fov.beyond if traces[name].bound == "flat"]
    if flat:
        t = traces[flat[0]]
        said, _ = t.angle(t.poly_end)
        fov.warnings.append(
            f"the calibration's projection flattens past {fov.imaged_deg:.1f} deg off axis (dr/dtheta "
            f"{t.slope[t.end]:.0f} px/rad, {100 * t.slope[t.end] / t.slope[0]:.0f} % of the centre's): the field "
            f"of view stops there, where taken further it would put the image's {flat[0]} at {math.degrees(said):.1f} "
            "deg; this calibration does not fix the angles near the rim (calibrate with the target near the rim)"
        )


__all__ = ["BOUNDS", "MAX_SENSITIVITY_DEG", "FieldOfView", "field_of_view"]
