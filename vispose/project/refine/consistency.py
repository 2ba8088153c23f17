"""The consistency figure of an object's pose over frames spread over the sequence, one that
keeps growing with the error (the outline-to-edge distance of :meth:`Problem.scores` stops at
its 10 px cap: 5 cm and 20 cm off read alike).

Per frame, at the pose being judged:

* ``matched``: the fraction of the rendered outline's points that have an image edge (or the
  colour contour) within :data:`MATCH_PX` pixels along their normal, the residuals refine
  fits: near 1 in place, falling as the outline leaves the object's edges;
* ``offset_px``: how far the outline sits from where the image shows it. Where the frame's
  outline is matched (at least :data:`GOOD_MATCHED`) it already lies on the image's edges, and
  the offset is the length of the shift that best lays it on its own matches
  (:func:`residual_shift`, within :data:`LOCAL_PX`). Elsewhere it is the length of the image
  shift that lays the whole outline onto edges of its own orientation (oriented chamfer cost
  truncated at :data:`CHAMFER_PX`, every shift within a window of twice the object's projected
  size, at least :data:`MIN_WINDOW_PX`, by template matching): of the cost's deepest local
  minima, the smallest shift about as good as the best by both the chamfer cost and the matched
  fraction (:data:`COST_MARGIN`, :data:`MATCHED_MARGIN`), since seafloor texture offers far
  shifts nearly as good as the object's own, weaker edges. It grows with the error as the
  projection does (about 4 px per cm at a metre, for the tiny preset's camera) instead of
  saturating; where no shift lays at least :data:`FOUND_FRACTION` of the outline on edges the
  object is farther off than the window, and the figure is the window's radius, a lower bound
  (``lower_bound``). Where that shift is farther than :data:`LOCAL_PX` but does not clearly lay
  more of the outline on edges than no shift (:func:`clearly_better`), the object may be where
  it is drawn and only partly seen (hidden by scenery the project does not model): the frame's
  offset is undetermined (``undetermined``; NaN, left out of the mean, said in the text).

What counts as good (:data:`GOOD_OFFSET_PX`, :data:`GOOD_MATCHED`) comes from measurements on
synthetic sequences (``tests/vispose/project/test_project_consistency.py``; the tiny preset at
scale 0.5, handles 0.5-1.5 m from the camera): in place the offset reads 0.1-0.3 px with 98 %
matched; 1 cm off 2.5-3.3 px (62-73 %) for a near handle, 0.3-1.0 px (91-97 %) for a far one,
whose image moves less per centimetre; 5 / 10 / 20 cm off 12-18 / 25-35 / 54-69 px.
"""

from __future__ import annotations

import math
import threading
import weakref
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from vispose.project.model import AnnotationProject
from vispose.project.outline import EdgeMaps, edge_maps, match_edges
from vispose.project.refine.options import N_BINS
from vispose.project.refine.problem import Observation, Problem
from vispose.project.refine.search import oriented_edge_distances
from vispose.transforms import invert_T
from vispose.typing import F32, F64

#: An outline point counts as matched with an edge within this many pixels along its normal.
MATCH_PX = 2.0
#: Oriented chamfer distances of the shift search stop here (pixels): an outline point far from
#: every edge costs the same wherever it is.
CHAMFER_PX = 4.0
#: Image edges are Canny edges of the colour image, thresholds from this percentile of the
#: colour gradient over the search window.
EDGE_PERCENTILE = 90.0
#: The shift window's radius is twice the object's projected size, at least this (pixels) ...
MIN_WINDOW_PX = 48.0
#: ... and at most this (pixels).
MAX_WINDOW_PX = 320.0
#: The best shift counts as found where this fraction of the outline lies within
#: :data:`MATCH_PX` of an edge of its orientation.
FOUND_FRACTION = 0.5
#: The offset is the smallest shift of the shift cost's this many deepest local minima (and the
#: best shift within :data:`NEAR_PX` pixels of none) ...
CANDIDATES = 8
NEAR_PX = 2.0
#: ... whose cost is within this fraction of the lowest ...
COST_MARGIN = 0.2
#: ... and whose matched fraction is within this of the highest (measured on 956 frames of
#: synthetic sequences, handles 0-20 cm off: no in-place frame then reads more than 1 px, where
#: the lowest cost alone read 88-108 px on seafloor texture in 3 of 162)
MATCHED_MARGIN = 0.1
#: Where a frame's matched fraction is at least :data:`GOOD_MATCHED` the outline lies on the
#: image's edges, and its offset is the shift that best lays it on its own matches within this
#: radius (pixels; :func:`residual_shift`), not a search: a far shift that lays it on seafloor
#: texture is not the object. On 36 frames of handles in place on six 12-frame synthetic
#: sequences the shift search read 24-88 px in 5 frames that matched 85-100 %, this 0.0-0.6 px;
#: 1 cm off a far handle it reads 0.9-1.4 px where the outline moved 1.1-1.6 px.
LOCAL_PX = 2.0 * MATCH_PX
#: A frame's offset is undetermined (NaN, left out of the mean, counted in the text) where the
#: shift it would read (farther than :data:`LOCAL_PX`) does not clearly lay more of the outline
#: on edges (the refine's edge match within :data:`MATCH_PX`) than no shift: it gains less than
#: this fraction of the outline ...
CLEAR_GAIN = 0.1
#: ... or the outline in place already has this fraction matched (the object may be there,
#: partly seen: hidden by scenery the project does not model, or against a background of its
#: own shade) and the shift does not reach :data:`GOOD_MATCHED`, as a wholly seen object's true
#: shift does. Measured at the truth on two synthetic sequences with unmodelled occluders, where
#: the shift search read 15-193 px on tag and texture edges: a soi handle 22 % / 55 % visible
#: matched 0.52 / 0.49 in place and 0.73 / 0.63 at its shift; a umich handle 37-50 % visible
#: 0.58-0.67 in place and 0.73-0.78 shifted. Off the truth by 1 / 2 / 5 / 10 / 20 cm (seed 37)
#: the shift reached 0.73-1.0 / 0.74-0.96 / 0.66-0.93 / 0.55-0.78 / 0.64-0.88 from 0.33-0.57 /
#: 0.24-0.31 / 0.24-0.43 / 0.34-0.52 / 0.21-0.38 in place.
PARTLY_SEEN = 0.45
#: A pose is good when its mean offset is at most this (pixels) ...
GOOD_OFFSET_PX = 1.0
#: ... and at least this fraction of its outline is matched.
GOOD_MATCHED = 0.8


@dataclass(frozen=True)
class Consistency:
    """The consistency figure of one object at one pose, over ``frames`` (image names), with
    the per-frame values (NaN where the object is not in view)."""

    frames: tuple[str, ...]
    offset_px: tuple[float, ...]
    matched: tuple[float, ...]
    lower_bound: tuple[bool, ...]
    #: per frame: no shift clearly lays more of the outline on edges (:data:`CLEAR_GAIN`); its
    #: offset is NaN, left out of the mean (empty: none)
    undetermined: tuple[bool, ...] = ()

    @property
    def mean_offset_px(self) -> float:
        v = np.asarray(self.offset_px, dtype=np.float64)
        v = v[np.isfinite(v)]
        return float(v.mean()) if len(v) else math.nan

    @property
    def mean_matched(self) -> float:
        v = np.asarray(self.matched, dtype=np.float64)
        v = v[np.isfinite(v)]
        return float(v.mean()) if len(v) else math.nan

    @property
    def in_view(self) -> bool:
        return math.isfinite(self.mean_matched)

    @property
    def n_undetermined(self) -> int:
        return int(sum(self.undetermined))

    @property
    def good(self) -> bool:
        return self.in_view and self.mean_offset_px <= GOOD_OFFSET_PX and self.mean_matched >= GOOD_MATCHED

    def text(self) -> str:
        """One line: the offset, the matched fraction and the verdict with what counts as good."""
        if not self.in_view:
            return "not in view in any chosen frame"
        more = ">" if any(self.lower_bound) else ""
        if self.n_undetermined:
            why = (
                f"no shift clearly lays more of its outline on edges in {self.n_undetermined} of "
                f"{len(self.frames)} frames (partly hidden, e.g. by scenery the project does not model, or "
                "low contrast there)"
            )
            if not math.isfinite(self.mean_offset_px):
                return (
                    f"offset undetermined: {why}; {100 * self.mean_matched:.0f} % of outline within {MATCH_PX:g} px: "
                    f"off (good: <= {GOOD_OFFSET_PX:g} px, >= {100 * GOOD_MATCHED:.0f} %)"
                )
            return f"{self._line(more)}; those frames are left out of the offset: {why}"
        return self._line(more)

    def _line(self, more: str) -> str:
        verdict = "good" if self.good else "off"
        return (
            f"offset {more}{self.mean_offset_px:.1f} px, {100 * self.mean_matched:.0f} % of outline within "
            f"{MATCH_PX:g} px over {len(self.frames)} frames: {verdict} "
            f"(good: <= {GOOD_OFFSET_PX:g} px, >= {100 * GOOD_MATCHED:.0f} %)"
        )


def object_consistency(refiner: Any, object_id: int, frames: int = 6, world_T_obj: F64 | None = None) -> Consistency:
    """The consistency figure of an object of ``refiner``'s project (a
    :class:`~vispose.project.refine.api.ProjectRefiner`) over ``frames`` frames spread over the
    sequence, at ``world_T_obj`` (default: its pose)."""
    T = np.asarray(refiner.pose_of(object_id) if world_T_obj is None else world_T_obj, dtype=np.float64)
    return _measured(refiner, object_id, frames, T)[0]


def _measured(refiner: Any, object_id: int, frames: int, T: F64) -> tuple[Consistency, Problem | None]:
    """The figure at ``T`` and the problem it was measured on (``None``: in view in no frame)."""
    chosen = refiner.frames_for(object_id, frames, T)
    if not chosen:
        return Consistency((), (), (), ()), None
    names = tuple(refiner.inputs.sequence.frames[i] for i in chosen)
    problem = refiner._problem(object_id, chosen)
    return measure(problem, T, names), problem


def fitted_uncertainty(
    refiner: Any, object_id: int, frames: int, world_T_obj: F64, camera_cov: Any = None
) -> tuple[Consistency, Any]:
    """The consistency figure at ``world_T_obj`` and, only where it is good, the outline fit's
    label uncertainty there (:func:`vispose.project.uncertainty.edge_uncertainty`, on the same
    frames and problem): a fit to edges that are not the object's has a small, meaningless sigma.
    ``(figure, None)`` otherwise. ``camera_cov``: per image the camera's covariance (None: the
    cameras taken as exact).

    Of an object mounted on a moving body ``world_T_obj`` is its ``body_T_obj`` and the problem's
    cameras are each frame's ``body_T_cam``: the same formula gives the uncertainty in the body's
    frame, each camera's covariance being its pose's in the body frame
    (:func:`vispose.project.bodies.body_camera_covariances`: the body seen from the camera where
    tag SLAM wrote it, else ``camera_cov`` plus the body's world pose's), what the click solve
    stores and the export composes per frame (:func:`vispose.project.bodies.mounted_label`)."""
    from vispose.project.uncertainty import edge_uncertainty

    T = np.asarray(world_T_obj, dtype=np.float64)
    fig, problem = _measured(refiner, object_id, frames, T)
    if not fig.good or problem is None:
        return fig, None
    body = refiner.project.instance(object_id).body
    if body is not None:
        from vispose.project.bodies import body_camera_covariances

        ref = {f.name: f.world_T_cam for f in problem.frames}  # body_T_cam (ProjectRefiner.ref_T_cam)
        camera_cov = body_camera_covariances(refiner.project, refiner.inputs, body, ref, camera_cov or {})
    return fig, edge_uncertainty(problem, T, camera_cov)


def consistency_figures(
    project: AnnotationProject, inputs: Any, object_ids: Sequence[int], frames: int = 6
) -> dict[int, Consistency]:
    """:func:`object_consistency` of each object (a headless renderer of its own)."""
    from vispose.project.refine.api import ProjectRefiner

    refiner = ProjectRefiner(project, inputs)
    try:
        return {oid: object_consistency(refiner, oid, frames) for oid in object_ids}
    finally:
        refiner.close()


def measure(problem: Problem, T: F64, names: tuple[str, ...]) -> Consistency:
    """The consistency figure of ``problem``'s object at ``world_T_obj`` ``T`` over its frames."""
    by_frame = {id(item[0]): item for item in problem.observations(T, 1.0)}
    offsets, matched, lower, unsure = [], [], [], []
    for f in problem.frames:
        item = by_frame.get(id(f))
        unsure.append(False)
        if item is None:
            offsets.append(math.nan)
            matched.append(math.nan)
            lower.append(False)
            continue
        s = item[4]
        r, w = problem.residuals(T, [item], MATCH_PX * s, problem.options.regions)
        matched.append(float(np.mean((w > 0) & (np.abs(r) <= MATCH_PX * s))) if len(r) else math.nan)
        if matched[-1] >= GOOD_MATCHED:  # the outline lies on the edges: its residuals' shift
            r, w = problem.residuals(T, [item], LOCAL_PX * s, problem.options.regions)
            off, bound = residual_shift(r, w, item[2], LOCAL_PX * s), False
        else:
            off, bound, at_zero, at_shift = shift_and_gain(problem, T, item)
            if off > LOCAL_PX * s and not clearly_better(at_zero, at_shift):
                off, bound, unsure[-1] = math.nan, False, True
        offsets.append(off / s)
        lower.append(bound)
    return Consistency(names, tuple(offsets), tuple(matched), tuple(lower), tuple(unsure))


def residual_shift(r: F64, w: F64, normals: F64, radius: float) -> float:
    """The length (pixels) of the image shift ``d`` that best lays the outline on its matches:
    least squares of ``r + n . d`` over the points matched within ``radius`` (``r`` and ``w``
    from :meth:`Problem.residuals`, ``n`` the outline normals). A direction no normal constrains
    (a straight edge's length) is damped to no shift."""
    ok = (w > 0) & (np.abs(r) <= radius)
    if ok.sum() < 3:
        return math.nan
    n, rr = normals[ok], r[ok]
    A = n.T @ n
    d = -np.linalg.solve(A + 1e-3 * np.trace(A) * np.eye(2), n.T @ rr)
    return float(np.hypot(*d))


def clearly_better(at_zero: float, at_shift: float) -> bool:
    """Whether a shift that lays ``at_shift`` of the outline on edges, where no shift lays
    ``at_zero``, clearly shows the object there (:data:`CLEAR_GAIN`, :data:`PARTLY_SEEN`)."""
    if at_shift - at_zero < CLEAR_GAIN:
        return False
    return at_zero < PARTLY_SEEN or at_shift >= GOOD_MATCHED


def shift_and_gain(problem: Problem, T: F64, item: Observation) -> tuple[float, bool, float, float]:
    """``(pixels, lower_bound, at_zero, at_shift)``: the length of the image shift that best lays
    the outline of one frame on edges of its own orientation (see the module docstring), whether
    it is only a lower bound, and the fraction of the outline on edges (within :data:`MATCH_PX`
    by the refine's edge match) with no shift and with that one."""
    f, pts_obj, normals, cam, s, _runs = item
    cam_T_obj = invert_T(f.world_T_cam) @ T
    uv, ok = cam.project_valid(pts_obj @ cam_T_obj[:3, :3].T + cam_T_obj[:3, 3])
    uv, normals = np.asarray(uv, dtype=np.float64)[ok], normals[ok]
    if len(uv) == 0:
        return math.nan, False, math.nan, math.nan
    lo, hi = np.floor(uv.min(axis=0)).astype(int), np.ceil(uv.max(axis=0)).astype(int)
    size = float(max(hi - lo))
    R = int(round(min(max(2.0 * size, MIN_WINDOW_PX * s), MAX_WINDOW_PX * s)))
    image = f.image if s >= 0.999 else _reduced(f.image, (cam.width, cam.height))
    window = (lo[0] - R, lo[1] - R, hi[0] + R + 1, hi[1] + R + 1)  # the outline's box at every shift (px)
    dt = oriented_distances(image, window)
    bins = np.rint(np.mod(np.arctan2(normals[:, 1], normals[:, 0]), np.pi) / np.pi * N_BINS).astype(int) % N_BINS
    pix = np.rint(uv - lo).astype(int)
    th, tw = hi[1] - lo[1] + 1, hi[0] - lo[0] + 1
    cost = np.zeros((2 * R + 1, 2 * R + 1), np.float32)
    for k in range(N_BINS):
        sel = bins == k
        if not sel.any():
            continue
        tmpl = np.zeros((th, tw), np.float32)
        np.add.at(tmpl, (pix[sel, 1], pix[sel, 0]), 1.0)
        cost += cv2.matchTemplate(dt[k], tmpl, cv2.TM_CCORR)
    cost /= len(uv)
    dx, dy, at_zero, at_shift = _smallest_good_shift(cost, R, _window_maps(image, window), uv, normals)
    shifted = pix + np.array([dx, dy])  # within the window's dt maps: pixel of the crop's origin
    hits = dt[bins, shifted[:, 1], shifted[:, 0]] <= MATCH_PX
    if float(hits.mean()) < FOUND_FRACTION:
        return float(R), True, at_zero, at_shift
    return _subpixel(cost, dx, dy, R), False, at_zero, at_shift


def _window_maps(image: np.ndarray, box: tuple[int, int, int, int]) -> EdgeMaps | None:
    """The refine's edge lookup (:func:`vispose.project.outline.edge_maps`) over the part of
    ``box`` (u0, v0, u1, v1) inside the image (None: too little of it is)."""
    inside = _in_image(image, box)
    if inside is None:
        return None
    a0, b0, a1, b1 = inside
    crop = np.ascontiguousarray(image[b0:b1, a0:a1])
    return edge_maps(crop if crop.ndim == 3 else np.repeat(crop[:, :, None], 3, axis=2), (float(a0), float(b0)))


def _in_image(image: np.ndarray, box: tuple[int, int, int, int]) -> tuple[int, int, int, int] | None:
    """The part (u0, v0, u1, v1) of ``box`` inside ``image`` (None: less than 3 x 3 pixels)."""
    h, w = image.shape[:2]
    a0, b0, a1, b1 = max(box[0], 0), max(box[1], 0), min(box[2], w), min(box[3], h)
    return None if a1 - a0 < 3 or b1 - b0 < 3 else (a0, b0, a1, b1)


def _smallest_good_shift(
    cost: F32, R: int, maps: EdgeMaps | None, uv: F64, normals: F64
) -> tuple[int, int, float, float]:
    """The shift (index into ``cost``, window radius ``R``) the offset reads: of the cost's
    :data:`CANDIDATES` deepest local minima and the best shift within :data:`NEAR_PX` of none,
    the smallest whose chamfer cost is within :data:`COST_MARGIN` of the lowest and whose
    matched fraction (the outline points with an edge of the refine's edge match within
    :data:`MATCH_PX` along their normal, the outline shifted) within :data:`MATCHED_MARGIN` of
    the highest. On textured ground some far shift lays the outline on texture edges about as
    well as the object's own (weaker) edges do: only a shift clearly better by both counts wins.
    ``(dx, dy, at_zero, at_pick)``: the pick and the matched fractions with no shift and with
    the pick's (-inf and 1 without maps)."""
    n = 2 * R + 1
    yy, xx = np.mgrid[-R : R + 1, -R : R + 1]
    dist = np.hypot(xx, yy)
    minima = cost <= cv2.erode(cost, np.ones((7, 7), np.uint8), borderType=cv2.BORDER_REPLICATE)
    idx = np.flatnonzero(minima)
    idx = idx[np.argsort(cost.ravel()[idx], kind="stable")][:CANDIDATES]
    near = int(np.argmin(np.where(dist <= NEAR_PX, cost, np.inf)))
    cands = list(dict.fromkeys([int(near), *map(int, idx)]))
    c = cost.ravel()[cands]
    shifts = [np.array([j % n - R, j // n - R], dtype=np.float64) for j in cands]
    if maps is None:
        matched, at_zero = np.ones(len(cands)), -math.inf
    else:
        matched = np.array([float(match_edges(maps, uv + d, normals, MATCH_PX)[1].mean()) for d in shifts])
        at_zero = float(match_edges(maps, uv, normals, MATCH_PX)[1].mean())
    good = (c <= (1.0 + COST_MARGIN) * c.min()) & (matched >= matched.max() - MATCHED_MARGIN)
    if not good.any():  # no shift is best by both counts: the lowest cost
        good = c == c.min()
    pick = min((k for k, g in enumerate(good) if g), key=lambda k: float(dist.ravel()[cands[k]]))
    dy, dx = divmod(cands[pick], n)
    return dx, dy, at_zero, float(matched[pick])


def _subpixel(cost: F32, dx: int, dy: int, R: int) -> float:
    """The shift's length with each axis refined by a parabola through the minimum."""

    def vertex(a: float, b: float, c: float) -> float:
        den = a - 2 * b + c
        return float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den > 1e-9 else 0.0

    fx = vertex(cost[dy, dx - 1], cost[dy, dx], cost[dy, dx + 1]) if 0 < dx < 2 * R else 0.0
    fy = vertex(cost[dy - 1, dx], cost[dy, dx], cost[dy + 1, dx]) if 0 < dy < 2 * R else 0.0
    return float(math.hypot(dx - R + fx, dy - R + fy))


#: Frames reduced to the figure's working scale, by the identity of the full-resolution image
#: (the refiner's cached frames are the same arrays from one measure to the next); an entry
#: goes with its image.
_REDUCED: dict[int, tuple[weakref.ref[np.ndarray], tuple[int, int], np.ndarray]] = {}
_REDUCED_LOCK = threading.RLock()  # the callback may run in a collection inside the lock


def _reduced(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``image`` resized to ``size`` (w, h) with INTER_AREA, once per image and size."""
    key = id(image)
    with _REDUCED_LOCK:
        hit = _REDUCED.get(key)
        if hit is not None and hit[0]() is image and hit[1] == size:
            return hit[2]
    out = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA))

    def drop(ref: weakref.ref[np.ndarray]) -> None:
        with _REDUCED_LOCK:
            if _REDUCED.get(key, (None,))[0] is ref:
                del _REDUCED[key]

    with _REDUCED_LOCK:
        _REDUCED[key] = (weakref.ref(image, drop), size, out)
    return out


def oriented_distances(image: np.ndarray, box: tuple[int, int, int, int]) -> F32:
    """Distance (pixels, truncated at :data:`CHAMFER_PX`) to the nearest image edge of each
    orientation bin, (N_BINS, H, W) over ``box`` (u0, v0, u1, v1) of the image (blurred; the
    coarse search's edges, :func:`~vispose.project.refine.search.oriented_edge_distances`);
    pixels of the box outside the image are far from every edge."""
    u0, v0, u1, v1 = box
    out = np.full((N_BINS, v1 - v0, u1 - u0), CHAMFER_PX, np.float32)
    inside = _in_image(image, box)
    if inside is None:
        return out
    a0, b0, a1, b1 = inside
    crop = cv2.GaussianBlur(np.ascontiguousarray(image[b0:b1, a0:a1]), (0, 0), 1.0)
    out[:, b0 - v0 : b1 - v0, a0 - u0 : a1 - u0] = oriented_edge_distances(crop, CHAMFER_PX, EDGE_PERCENTILE)
    return out


__all__ = [
    "CHAMFER_PX",
    "CLEAR_GAIN",
    "PARTLY_SEEN",
    "FOUND_FRACTION",
    "GOOD_MATCHED",
    "GOOD_OFFSET_PX",
    "MATCH_PX",
    "MATCHED_MARGIN",
    "COST_MARGIN",
    "LOCAL_PX",
    "Consistency",
    "clearly_better",
    "shift_and_gain",
    "consistency_figures",
    "fitted_uncertainty",
    "object_consistency",
    "measure",
    "residual_shift",
    "oriented_distances",
]
