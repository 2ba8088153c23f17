"""Conservative image rectangles of objects, from their bounding spheres.

An object whose bounding sphere (centre c, radius R, camera frame) does not contain the
camera lies inside the cone of half-angle ``asin(R / |c|)`` around c's direction. Inside the
field of view the camera model maps cones to regions bounded by the image of their boundary
circle, so the box of that circle's image (sampled, widened by a margin) bounds the object's
pixels. Cones reaching past ``max_angle`` or spheres around the camera give the whole image.
Used to clear, read back and scan only the part of the buffers a frame touches.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel

Rect = tuple[int, int, int, int]  # x0, y0, x1, y1: pixel columns x0..x1-1, rows y0..y1-1

_SAMPLES = 48
_MARGIN_PX = 3
_PHI = np.linspace(0.0, 2.0 * math.pi, _SAMPLES, endpoint=False)
_COS, _SIN = np.cos(_PHI), np.sin(_PHI)


def sphere_rect(camera: CameraModel, centre_cam: NDArray[np.float64], radius: float) -> Rect | None:
    """Pixel rectangle holding the image of a sphere, None when it is wholly out of view."""
    w, h = camera.width, camera.height
    full: Rect = (0, 0, w, h)
    with np.errstate(over="ignore", invalid="ignore"):
        dist = float(np.linalg.norm(centre_cam))
    if not (math.isfinite(dist) and math.isfinite(radius)):  # too far to represent: out of view
        return None
    if dist <= radius * 1.001 + 1e-9:
        return full
    alpha = math.asin(min(radius / dist, 1.0))
    axis = centre_cam / dist
    theta_c = math.acos(max(-1.0, min(1.0, float(axis[2]))))
    if theta_c - alpha > camera.max_angle:
        return None
    alpha = min(alpha * 1.05 + 1e-3, math.pi / 2)
    if theta_c + alpha >= camera.max_angle or alpha >= math.pi / 2 - 1e-3:
        return full
    # orthonormal frame around the cone axis (cross products written out: np.cross costs more
    # than the rest of this function on 3-vectors)
    ax, ay, az = (float(a) for a in axis)
    if abs(ax) < 0.9:  # axis x (1, 0, 0)
        e1 = np.array([0.0, az, -ay])
    else:  # axis x (0, 1, 0)
        e1 = np.array([-az, 0.0, ax])
    e1 /= math.sqrt(float(e1 @ e1))
    e2 = np.array([ay * e1[2] - az * e1[1], az * e1[0] - ax * e1[2], ax * e1[1] - ay * e1[0]])
    ring = math.cos(alpha) * axis + math.sin(alpha) * (_COS[:, None] * e1 + _SIN[:, None] * e2)
    uv = camera.project(ring)
    if theta_c < alpha:  # the cone holds the optical axis: its image holds the principal point
        uv = np.vstack([uv, [[camera.cx, camera.cy]]])
    # sampling the circle misses at most the sagitta between samples: widen by it
    span = float(np.max(uv.max(axis=0) - uv.min(axis=0)))
    margin = _MARGIN_PX + span * (1.0 - math.cos(math.pi / _SAMPLES))
    x0 = max(int(math.floor(uv[:, 0].min() - margin)), 0)
    y0 = max(int(math.floor(uv[:, 1].min() - margin)), 0)
    x1 = min(int(math.ceil(uv[:, 0].max() + margin)) + 1, w)
    y1 = min(int(math.ceil(uv[:, 1].max() + margin)) + 1, h)
    if x0 >= x1 or y0 >= y1:
        return None
    return (x0, y0, x1, y1)


def union(*rects: Rect | None) -> Rect | None:
    """Smallest rectangle holding all of ``rects`` (None is empty; no rectangle: None)."""
    out: Rect | None = None
    for r in rects:
        if r is not None:
            out = r if out is None else (min(out[0], r[0]), min(out[1], r[1]), max(out[2], r[2]), max(out[3], r[3]))
    return out
