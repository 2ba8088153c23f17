"""Outlines and image edges for the multi-frame refinement (:mod:`vispose.project.refine`).

* :func:`choose_frames`: K frames spread over a sequence where an object projects large, in
  view, and not covered by nearer objects (projected sample points, ``camera.project``);
* :func:`outline`: the silhouette pixels of an object in a rendered id buffer (the renderer's,
  through the fisheye model), their outward normals and the surface points behind them;
* :func:`edge_maps` / :func:`match_edges`: the nearest image edge along each outline normal,
  with sub-pixel positions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from vispose.project.regions import mask_runs
from vispose.transforms import invert_T
from vispose.typing import F32, F64, U8, Mask

#: Edges weaker than this percentile of the colour gradient in the object's region are ignored.
EDGE_PERCENTILE = 60.0
#: The rendered mask is blurred by this (Gaussian sigma, pixels) before its 0.5 level is taken
#: for the silhouette. The mask holds a pixel where its centre lies inside the silhouette, so how
#: deep a boundary pixel's centre lies inside depends on the outline's slope and where it crosses
#: the grid (0.5 px on average along the grid, 0.7 px at 45 degrees: no constant shift fits);
#: the level is right on average at every slope, each point within half a pixel (less 0.5
#: sigma^2 times the curvature: 0.05 px where the outline turns on a 10-pixel radius).
MASK_BLUR_PX = 1.0
#: The 0.5 level is looked for this far either side of a boundary pixel along its normal.
LEVEL_REACH_PX = 1.5
#: Images are blurred by this (Gaussian sigma, pixels) before their edges are looked for.
EDGE_BLUR_PX = 1.0


# ---------------------------------------------------------------------------------- frames


def sample_points(mesh: Any, n: int = 256) -> F64:
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    if len(verts) <= n:
        return verts
    idx = np.linspace(0, len(verts) - 1, n).astype(int)
    return verts[idx]


def choose_frames(
    camera: Any,
    world_T_cam: Sequence[F64 | None],
    candidates: Sequence[int],
    world_T_obj: F64,
    points_obj: F64,
    k: int,
    others: Sequence[tuple[F64, F64]] | Callable[[int], Sequence[tuple[F64, F64]]] = (),
) -> list[int]:
    """K frame indices spread over ``candidates`` where the object projects large, inside the
    view, and its box is not covered by nearer objects (``others``: ``(world_T_obj, points_obj)``,
    or a function of the frame index giving them in that frame, e.g. where some move)."""
    scores = np.zeros(len(candidates))
    for n, i in enumerate(candidates):
        T_cam = world_T_cam[i]
        if T_cam is None:
            continue
        cam_T_world = invert_T(T_cam)
        box, depth, inside = project_box(camera, cam_T_world @ world_T_obj, points_obj)
        if box is None or inside < 0.9:
            continue
        area = (box[2] - box[0]) * (box[3] - box[1])
        covered = 0.0
        for T_o, pts_o in others(i) if callable(others) else others:
            ob, od, _ = project_box(camera, cam_T_world @ T_o, pts_o)
            if ob is None or od >= depth:
                continue
            ix = max(0.0, min(box[2], ob[2]) - max(box[0], ob[0])) * max(0.0, min(box[3], ob[3]) - max(box[1], ob[1]))
            covered += ix / max(area, 1e-9)
        scores[n] = math.sqrt(area) * inside * max(0.0, 1.0 - covered)
    good = [c for c, s in zip(candidates, scores, strict=True) if s > 0 and s >= 0.4 * scores.max()]
    if not good:
        return []
    if len(good) <= k:
        return list(good)
    score_of = dict(zip(candidates, scores, strict=True))
    bins = np.array_split(np.asarray(good), k)
    return [int(max(b, key=lambda i: score_of[int(i)])) for b in bins if len(b)]


def project_box(camera: Any, cam_T_obj: F64, points_obj: F64) -> tuple[F64 | None, float, float]:
    pc = points_obj @ cam_T_obj[:3, :3].T + cam_T_obj[:3, 3]
    uv, ok = camera.project_valid(pc)
    ok = ok & (uv[:, 0] >= 0) & (uv[:, 0] <= camera.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= camera.height - 1)
    if ok.sum() < 3:
        return None, math.inf, 0.0
    u = uv[ok]
    return (
        np.array([u[:, 0].min(), u[:, 1].min(), u[:, 0].max(), u[:, 1].max()]),
        float(np.linalg.norm(cam_T_obj[:3, 3])),
        float(ok.mean()),
    )


# ---------------------------------------------------------------------------------- edges


@dataclass
class EdgeMaps:
    """One frame crop at one scale for the edge search: the colour image (float32, blurred),
    the colour-gradient magnitude that counts as an edge there, and the crop's origin."""

    image: F32
    strong: float
    origin: tuple[float, float] = (0.0, 0.0)  # (u0, v0) of the crop in the (scaled) image
    raw: F32 | None = None  # the crop unblurred (float32), for the colour contour


def edge_maps(image_bgr: U8, origin: tuple[float, float] = (0.0, 0.0)) -> EdgeMaps:
    """Edge lookup of an image crop whose top-left pixel is ``origin`` (u0, v0) of the image."""
    img = cv2.GaussianBlur(image_bgr.astype(np.float32), (0, 0), EDGE_BLUR_PX)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    mag = np.sqrt(np.sum(gx * gx + gy * gy, axis=2))
    strong = max(float(np.percentile(mag, EDGE_PERCENTILE)), 1.0)
    return EdgeMaps(np.asarray(img, dtype=np.float32), strong, origin, image_bgr.astype(np.float32))


def match_edges(maps: EdgeMaps, uv: F64, normals: F64, radius: float) -> tuple[F64, Mask]:
    """Signed offset (N,) along each outline normal to the nearest image edge within
    ``radius`` pixels, and whether there is one.

    Candidates are the local maxima of the colour change along the normal that are stronger
    than the crop's ``strong``, with sub-pixel positions from a parabola through the peak."""
    n = len(uv)
    if n == 0:
        return np.zeros(0), np.zeros(0, bool)
    step = 0.5
    ts = np.arange(-radius - step, radius + step + 1e-9, step, dtype=np.float32)
    nx, ny = normals[:, 0:1].astype(np.float32), normals[:, 1:2].astype(np.float32)
    px = (uv[:, 0] - maps.origin[0])[:, None].astype(np.float32) + ts[None, :] * nx
    py = (uv[:, 1] - maps.origin[1])[:, None].astype(np.float32) + ts[None, :] * ny
    col = cv2.remap(maps.image, px, py, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=(-1e4,) * 3)
    valid_line = np.all(col > -1e3, axis=2)
    diff = np.zeros(col.shape[:2], np.float32)
    diff[:, 1:-1] = np.linalg.norm(col[:, 2:] - col[:, :-2], axis=2) / (2 * step)
    is_peak = np.zeros_like(diff, dtype=bool)
    is_peak[:, 1:-1] = (diff[:, 1:-1] >= diff[:, :-2]) & (diff[:, 1:-1] > diff[:, 2:]) & (diff[:, 1:-1] >= maps.strong)
    is_peak[:, [0, 1, -2, -1]] = False
    is_peak &= valid_line
    dist = np.where(is_peak, np.abs(ts)[None, :], np.inf)
    k = np.argmin(dist, axis=1)
    rows = np.arange(n)
    ok = np.isfinite(dist[rows, k])
    km, kp = np.clip(k - 1, 0, len(ts) - 1), np.clip(k + 1, 0, len(ts) - 1)
    a, b, c = diff[rows, km], diff[rows, k], diff[rows, kp]
    den = a - 2 * b + c
    frac = np.where(den < -1e-9, 0.5 * (a - c) / np.where(den == 0, -1.0, den), 0.0)
    offset = ts[k].astype(np.float64) + np.clip(frac, -0.5, 0.5) * step
    return np.where(ok, offset, 0.0), ok


# ---------------------------------------------------------------------------------- outline


def level_crossing(blur: F32, uv_local: F64, normals: F64, level: float = 0.5) -> tuple[F64, Mask]:
    """Signed offset (N,) along each outward normal from ``uv_local`` (pixel coordinates of
    ``blur``) to where the blurred mask falls through ``level`` (the crossing nearest the
    point within :data:`LEVEL_REACH_PX`, linear between samples a quarter pixel apart), and
    whether there is one."""
    n = len(uv_local)
    if n == 0:
        return np.zeros(0), np.zeros(0, bool)
    step = 0.25
    ts = np.arange(-LEVEL_REACH_PX, LEVEL_REACH_PX + 1e-9, step, dtype=np.float32)
    px = uv_local[:, 0:1].astype(np.float32) + ts[None, :] * normals[:, 0:1].astype(np.float32)
    py = uv_local[:, 1:2].astype(np.float32) + ts[None, :] * normals[:, 1:2].astype(np.float32)
    vals = cv2.remap(blur, px, py, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
    a, b = vals[:, :-1] - level, vals[:, 1:] - level
    down = (a >= 0) & (b < 0)  # inside to outside between samples j and j + 1
    frac = a / np.where(down, a - b, 1.0)
    where = ts[:-1][None, :].astype(np.float64) + frac * step
    dist = np.where(down, np.abs(where), np.inf)
    k = np.argmin(dist, axis=1)
    rows = np.arange(n)
    ok = np.isfinite(dist[rows, k])
    return np.where(ok, where[rows, k], 0.0), ok


def outline(
    renderer: Any,
    camera: Any,
    world_T_cam: F64,
    objects: Sequence[Any],
    object_id: int,
    max_points: int,
    roi: tuple[int, int, int, int] | None = None,
) -> tuple[F64, F64, F64, F64]:
    """Silhouette pixels of ``object_id`` (N, 2), their outward unit normals in the image (N, 2),
    the surface points behind them in camera coordinates (N, 3) and how far each normal's line
    runs inside and outside the silhouette (N, 2; :func:`vispose.project.regions.mask_runs`),
    within ``roi`` (u0, v0, u1, v1) of the image. Boundaries against a nearer object (the
    occluder's outline) are left out."""
    ids_full, dist_full = renderer.render_ids(world_T_cam, objects)
    h_full, w_full = ids_full.shape
    u0, v0, u1, v1 = roi if roi is not None else (0, 0, w_full, h_full)
    u0, v0, u1, v1 = max(u0 - 1, 0), max(v0 - 1, 0), min(u1 + 1, w_full), min(v1 + 1, h_full)
    ids, dist = ids_full[v0:v1, u0:u1], dist_full[v0:v1, u0:u1]
    mine = ids == object_id
    if not mine.any():
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 2))
    m8 = mine.astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    eroded = cv2.erode(m8, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    boundary = mine & (eroded == 0)
    # a boundary pixel next to another object's pixel is that occluder's edge, not this one's
    other = (ids != 0) & ~mine
    if other.any():
        boundary &= cv2.dilate(other.astype(np.uint8), kernel) == 0
    # pixels on the image border (or the crop's) are cut by the frame, not the object's outline
    boundary[[0, -1], :] = False
    boundary[:, [0, -1]] = False
    v, u = np.nonzero(boundary)
    if len(u) > max_points:
        pick = np.linspace(0, len(u) - 1, max_points).astype(int)
        v, u = v[pick], u[pick]
    blur = cv2.GaussianBlur(m8.astype(np.float32), (0, 0), MASK_BLUR_PX, borderType=cv2.BORDER_REPLICATE)
    gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3)[v, u]
    gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)[v, u]
    norm = np.hypot(gx, gy)
    keep = norm > 1e-6
    u, v, gx, gy, norm = u[keep], v[keep], gx[keep], gy[keep], norm[keep]
    normals = -np.stack([gx / norm, gy / norm], axis=1)  # the mask decreases outward
    local = np.stack([u, v], axis=1).astype(np.float64)
    offset, found = level_crossing(blur, local, normals)
    d = dist[v, u].astype(np.float64)
    runs = mask_runs(mine, local, normals)
    # boundary pixel centres lie inside the silhouette: move each out to its sub-pixel outline
    uv = local + offset[:, None] * normals + np.array([u0, v0], dtype=np.float64)
    rays, ok = camera.unproject_valid(uv)
    ok &= np.isfinite(d) & found
    rays = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    return uv[ok], normals[ok], rays[ok] * d[ok, None], runs[ok]


__all__ = [
    "EDGE_PERCENTILE",
    "LEVEL_REACH_PX",
    "MASK_BLUR_PX",
    "EdgeMaps",
    "choose_frames",
    "edge_maps",
    "level_crossing",
    "match_edges",
    "outline",
    "project_box",
    "sample_points",
]
