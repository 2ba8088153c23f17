"""Sub-pixel outline points of a rendered mask (vispose.project.outline, issue 27).

A rendered id buffer holds a pixel where its centre lies inside the silhouette; the outline
points are the 0.5 level of that mask blurred (:func:`level_crossing`), which lies on the true
silhouette whatever the outline's slope. A constant shift of the boundary pixels' centres (the
0.25 px of before) cannot: how far a boundary pixel's centre lies inside the true outline
depends on the outline's slope and where it crosses the pixel grid.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from vispose.project.outline import MASK_BLUR_PX, level_crossing, outline


def _boundary(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0)
    v, u = np.nonzero(mask & (eroded == 0))
    keep = (u > 2) & (v > 2) & (u < mask.shape[1] - 3) & (v < mask.shape[0] - 3)
    return u[keep], v[keep]


def test_the_blurred_masks_level_lies_on_a_point_sampled_edge_at_every_slope():
    vv, uu = np.mgrid[0:64, 0:64].astype(np.float64)
    mean_depth = {}
    for deg in (0.0, 7.0, 22.5, 33.0, 45.0, 61.0, 80.0):
        n = np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg))])
        errors, depths = [], []
        for c in 31.0 + (np.arange(8) + 0.5) / 8:  # the edge n . (u, v) = c, crossing the grid anywhere
            mask = uu * n[0] + vv * n[1] <= c
            u, v = _boundary(mask)
            uv = np.stack([u, v], axis=1).astype(np.float64)
            normals = np.repeat(n[None, :], len(uv), axis=0)
            blur = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), MASK_BLUR_PX, borderType=cv2.BORDER_REPLICATE)
            off, ok = level_crossing(blur, uv, normals)
            assert ok.all()
            errors.append((uv + off[:, None] * normals) @ n - c)
            depths.append(c - uv @ n)
        err = np.concatenate(errors)
        # point samples do not tell where an edge crosses a pixel (an axis-aligned one: anywhere
        # within it), but the level is right on average and never off by more than half a pixel
        assert abs(float(err.mean())) < 0.05 and np.abs(err).max() <= 0.51, (deg, err.mean(), np.abs(err).max())
        mean_depth[deg] = float(np.concatenate(depths).mean())
    # what a constant shift would have to undo depends on the slope: 0.5 px deep on average
    # where the edge runs along the grid, 0.7 px at 45 degrees
    assert mean_depth[45.0] - mean_depth[0.0] > 0.15, mean_depth


class _DiscRenderer:
    """A stand-in renderer: a point-sampled disc of ``radius`` pixels at ``centre``, 1 m away."""

    def __init__(self, size: int, centre: tuple[float, float], radius: float) -> None:
        vv, uu = np.mgrid[0:size, 0:size].astype(np.float64)
        inside = np.hypot(uu - centre[0], vv - centre[1]) <= radius
        self.ids = np.where(inside, 5, 0).astype(np.int32)
        self.dist = np.where(inside, 1.0, np.inf).astype(np.float32)

    def render_ids(self, world_T_cam, objects):
        return self.ids, self.dist


def test_outline_points_lie_on_the_silhouette():
    from vispose.camera import KannalaBrandt

    cam = KannalaBrandt.create(96, 96, 80, 80, 47.5, 47.5, (0.0, 0.0, 0.0, 0.0))
    centre, radius = (47.3, 46.8), 17.6
    uv, normals, pts_cam, runs = outline(_DiscRenderer(96, centre, radius), cam, np.eye(4), [], 5, 400)
    assert len(uv) > 80 and len(pts_cam) == len(uv) == len(runs)
    r = np.hypot(uv[:, 0] - centre[0], uv[:, 1] - centre[1])
    # on average on the circle (the blur moves its level in by about sigma^2 / (2 R), 0.03 px), each
    # point within half a pixel
    assert abs(float(np.mean(r)) - radius) < 0.06 and float(np.abs(r - radius).max()) < 0.51, (
        r.mean(),
        r.min(),
        r.max(),
    )
    radial = (uv - np.array(centre)) / r[:, None]
    assert float(np.min(np.sum(radial * normals, axis=1))) > 0.98  # outward normals
