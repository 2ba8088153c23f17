"""The grid search for a wide basin before the Gauss-Newton levels: world-frame shifts and turns
scored by the truncated oriented chamfer distance of the outline points to the frames' edges."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from vispose.project.refine.options import CHAMFER_TRUNCATE_PX, N_BINS, SEARCH_GAIN
from vispose.project.refine.problem import Frame, Observation, Problem, apply_step
from vispose.transforms import invert_T
from vispose.typing import F32, F64


def search(problem: Problem, T: F64, scale: float, span_m: float, span_rad: float, steps: int) -> F64:
    """The best of grids of world-frame shifts (``steps``^3 within +-``span_m``), then of
    turns about the model centre (within +-``span_rad``), then shifts again, by the truncated
    oriented chamfer distance of the outline points to the frames' edges: a wide basin before
    the Gauss-Newton steps, so that thin parts are not taken for their far side."""
    obs = problem.observations(T, scale)
    if not obs:
        return T
    g = np.linspace(-1.0, 1.0, steps)
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    for kind, span in (("shift", span_m), ("turn", span_rad), ("shift", span_m / 2)):
        T = _grid_best(problem, T, obs, kind, grid * span)
    return T


def _grid_best(problem: Problem, T: F64, obs: list[Observation], kind: str, grid: F64) -> F64:
    centre = T[:3, :3] @ problem.centre_obj + T[:3, 3]
    steps = np.zeros((len(grid), 6))
    steps[:, slice(0, 3) if kind == "turn" else slice(3, 6)] = grid
    poses = apply_step(steps, T, centre)  # the grid's poses at once: turns about the centre, or moves
    Rs, ts = poses[:, :3, :3], poses[:, :3, 3]
    cost = np.zeros(len(grid))
    for f, pts_obj, normals, cam, s, _runs in obs:
        dt = chamfer_map(problem, f, s, cam)
        bins = np.rint(np.mod(np.arctan2(normals[:, 1], normals[:, 0]), np.pi) / np.pi * N_BINS).astype(int) % N_BINS
        cam_T_world = invert_T(f.world_T_cam)
        M = cam_T_world[:3, :3] @ Rs  # each grid pose's cam_R_obj (G, 3, 3) and cam_t_obj (G, 3)
        t = ts @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
        pc = pts_obj @ M.transpose(0, 2, 1) + t[:, None, :]
        uv, ok = cam.project_valid(pc.reshape(-1, 3))
        uv = uv.reshape(len(grid), -1, 2) - np.asarray(f.maps[s].origin, dtype=np.float64)
        h, w = dt.shape[1:]
        ui = np.clip(np.rint(uv[..., 0]).astype(int), 0, w - 1)
        vi = np.clip(np.rint(uv[..., 1]).astype(int), 0, h - 1)
        inside = ok.reshape(len(grid), -1) & (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1)
        inside &= (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
        cost += np.where(inside, dt[bins[None, :], vi, ui], CHAMFER_TRUNCATE_PX).mean(axis=1)
    i_best = int(np.argmin(cost))
    i_zero = int(np.argmin(np.linalg.norm(grid, axis=1)))
    if cost[i_best] > SEARCH_GAIN * cost[i_zero]:  # not clearly better: keep the start
        return T
    return poses[i_best]


def chamfer_map(problem: Problem, f: Frame, s: float, cam: Any) -> F32:
    """Truncated distance to the nearest edge of each orientation (bins, H, W) over the frame's
    crop at scale ``s``: an outline point is only near an edge that runs along it."""
    if s not in f.chamfer:
        maps = problem.maps(f, s, cam)
        gray = cv2.cvtColor(np.clip(maps.image, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY)
        f.chamfer[s] = oriented_edge_distances(gray, CHAMFER_TRUNCATE_PX)
    return f.chamfer[s]


def oriented_edge_distances(image: np.ndarray, truncate_px: float, percentile: float = 90.0) -> F32:
    """Distance (pixels, truncated at ``truncate_px``) to the nearest Canny edge of each of the
    :data:`N_BINS` orientation bins (an edge counts in the bins within one of its gradient's),
    (N_BINS, H, W), of a blurred ``uint8`` image, grey or colour (the gradient of the channel
    that changes most: a red handle on a grey-green floor differs in hue more than in
    brightness); Canny's thresholds from the ``percentile`` of that gradient (at least 8)."""
    img = image if image.ndim == 3 else image[:, :, None]
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3).reshape(*img.shape[:2], -1)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3).reshape(*img.shape[:2], -1)
    k = np.argmax(gx * gx + gy * gy, axis=2)[..., None]
    gx, gy = np.take_along_axis(gx, k, 2)[..., 0], np.take_along_axis(gy, k, 2)[..., 0]
    hi = max(float(np.percentile(np.hypot(gx, gy), percentile)), 8.0)
    edges = cv2.Canny(np.ascontiguousarray(image), 0.4 * hi, hi, L2gradient=True) > 0
    ys, xs = np.nonzero(edges)  # the orientation bins of the edge pixels only (the rest is far)
    b = np.mod(np.arctan2(gy[ys, xs], gx[ys, xs]), np.pi) / np.pi * N_BINS
    out = np.empty((N_BINS, *edges.shape), np.float32)
    for k in range(N_BINS):
        near = np.abs(np.mod(b - k + N_BINS / 2, N_BINS) - N_BINS / 2) <= 1.0
        src = np.full(edges.shape, 255, np.uint8)
        src[ys[near], xs[near]] = 0
        out[k] = np.minimum(cv2.distanceTransform(src, cv2.DIST_L2, 3), truncate_px)
    return out
