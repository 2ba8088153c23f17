"""The optimiser: Levenberg-Marquardt levels coarse to fine (the first one only moving the object),
from the start and from the grid search's start; the best-scoring result wins."""

from __future__ import annotations

import numpy as np

from vispose.project.placing import pose_change
from vispose.project.refine.options import RERENDER_M, RERENDER_RAD, mean_finite
from vispose.project.refine.problem import Problem, apply_step
from vispose.project.refine.search import search
from vispose.robust import huber_loss, huber_weight
from vispose.typing import F64

#: Residuals (pixels of each level) up to this count quadratically, beyond it linearly.
HUBER_PX = 1.0
#: The fitted offsets of the image's edges from the silhouette stay within this (pixels). The
#: outline points lie on the rendered silhouette to sub-pixel precision
#: (:func:`vispose.project.outline.level_crossing`), but the image's edges do not: a lit handle's
#: limb is dark, and its edges (gradient peaks) lie 0.3-0.7 px inside the silhouette, the colour
#: contour 0.2-0.5 px (synthetic sequences, at the truth, by model), so each matcher's offset is
#: fitted beside the pose rather than fixed.
MAX_EDGE_OFFSET_PX = 1.5


def solve(problem: Problem, T0: F64) -> tuple[F64, list[float]]:
    """The refined pose and its per-frame scores: the levels from the start and, when the
    grid search finds a clearly better start, from there too; the best-scoring result wins."""
    T0 = np.asarray(T0, dtype=np.float64).copy()
    o = problem.options
    starts = [T0]
    if o.search_m > 0:
        T = search(problem, T0, o.scales[0], o.search_m, o.search_rad, 7)
        T = search(problem, T, o.scales[min(1, len(o.scales) - 1)], o.search_m / 3, o.search_rad / 3, 5)
        if not np.array_equal(T, T0):
            starts.append(T)
    best: tuple[float, F64, list[float]] | None = None
    for start in starts:
        T = descend(problem, start)
        sc = problem.scores(T)
        m = mean_finite(sc)
        if best is None or m < best[0]:
            best = (m, T, sc)
    assert best is not None
    return best[1], best[2]


def robust_cost(r: F64, w: F64, radius: float) -> float:
    """The mean Huber cost of the matched residuals, an unmatched point (or one past ``radius``)
    costing as much as one at ``radius``: losing a match is not free, so a step cannot win by
    moving the outline off the edges it cannot fit."""
    k = HUBER_PX
    c = huber_loss(r, k) / k
    cap = radius - 0.5 * k
    return float(np.where(w > 0, np.minimum(c, cap), cap).mean()) if len(r) else 0.0


def descend(problem: Problem, T0: F64) -> F64:
    """Levels coarse to fine; per pass a new outline (render), then Levenberg-Marquardt steps on
    it, re-matched after each step and kept only where they lower :func:`robust_cost`. Beside
    the pose the steps fit how far the image's edges lie from the silhouette along its normals:
    one offset for the points the nearest edge matched and one for those the colour contour
    matched (:data:`MAX_EDGE_OFFSET_PX` at most)."""
    T = np.asarray(T0, dtype=np.float64).copy()
    o = problem.options
    levels = list(zip(o.scales, o.iterations, o.radius_px, strict=True))
    if o.shift_first and levels:  # the coarsest level moves the object first, then turns it too
        levels.insert(0, (levels[0][0], levels[0][1], levels[0][2] * 1.5))
    bias = np.zeros(2)  # full-resolution pixels along the outward normal: edges, colour contour
    for level, (scale, iters, radius) in enumerate(levels):
        shift_only = o.shift_first and level == 0
        free = np.r_[3:8] if shift_only else np.r_[0:8]
        regions = o.regions and not shift_only
        for _ in range(iters):  # a new outline (render) per pass
            obs = problem.observations(T, scale)
            if not obs:
                return T
            s = obs[0][4]
            T_outer = T
            r, w, kind = problem.residuals_by_kind(T, obs, radius, regions)
            r = r + bias[kind.astype(int)] * s
            J = _with_offsets(problem.jacobian(T, obs), kind)
            cost = robust_cost(r, w, radius)
            damping = 1e-3
            for _inner in range(4):  # Levenberg-Marquardt on this outline, re-matched each step
                wh = w * huber_weight(r, HUBER_PX)
                if wh.sum() < 12:
                    break
                Jf = J[:, free]
                A = Jf.T @ (Jf * wh[:, None])
                b = Jf.T @ (wh * r)
                n = A.shape[0]
                lam = damping * np.trace(A) / n + 1e-12
                step = np.zeros(8)
                step[free] = -np.linalg.solve(A + lam * np.eye(n), b)
                bias_try = np.clip(bias + step[6:] / s, -MAX_EDGE_OFFSET_PX, MAX_EDGE_OFFSET_PX)
                T_try = apply_step(step[:6], T, T[:3, :3] @ problem.centre_obj + T[:3, 3])
                r_try, w_try, kind_try = problem.residuals_by_kind(T_try, obs, radius, regions)
                r_try = r_try + bias_try[kind_try.astype(int)] * s
                cost_try = robust_cost(r_try, w_try, radius)
                if cost_try < cost:
                    T, r, w, cost, bias = T_try, r_try, w_try, cost_try, bias_try
                    J = _with_offsets(problem.jacobian(T, obs), kind_try)
                    damping = max(damping / 10, 1e-4)
                    if np.abs(step[:3]).max() < 1e-5 and np.abs(step[3:6]).max() < 1e-5:
                        break
                else:
                    damping *= 10
            moved, turned = pose_change(T_outer, T)
            if moved < RERENDER_M and turned < RERENDER_RAD:  # the outline would not change
                break
    return T


def _with_offsets(J: F64, by_region: np.ndarray) -> F64:
    """``J`` with the columns of the two offsets (edge-matched points, colour-contour ones)."""
    return np.concatenate([J, (~by_region)[:, None].astype(float), by_region[:, None].astype(float)], axis=1)
