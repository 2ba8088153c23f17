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
    it, re-matched after each step and kept only where they lower :func:`robust_cost`."""
    T = np.asarray(T0, dtype=np.float64).copy()
    o = problem.options
    levels = list(zip(o.scales, o.iterations, o.radius_px, strict=True))
    if o.shift_first and levels:  # the coarsest level moves the object first, then turns it too
        levels.insert(0, (levels[0][0], levels[0][1], levels[0][2] * 1.5))
    for level, (scale, iters, radius) in enumerate(levels):
        shift_only = o.shift_first and level == 0
        free = slice(3, 6) if shift_only else slice(0, 6)
        regions = o.regions and not shift_only
        for _ in range(iters):  # a new outline (render) per pass
            obs = problem.observations(T, scale)
            if not obs:
                return T
            T_outer = T
            r, w = problem.residuals(T, obs, radius, regions)
            J = problem.jacobian(T, obs)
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
                step = np.zeros(6)
                step[free] = -np.linalg.solve(A + lam * np.eye(n), b)
                T_try = apply_step(step, T, T[:3, :3] @ problem.centre_obj + T[:3, 3])
                r_try, w_try = problem.residuals(T_try, obs, radius, regions)
                cost_try = robust_cost(r_try, w_try, radius)
                if cost_try < cost:
                    T, r, w, cost = T_try, r_try, w_try, cost_try
                    J = problem.jacobian(T, obs)
                    damping = max(damping / 10, 1e-4)
                    if np.abs(step[:3]).max() < 1e-5 and np.abs(step[3:]).max() < 1e-5:
                        break
                else:
                    damping *= 10
            moved, turned = pose_change(T_outer, T)
            if moved < RERENDER_M and turned < RERENDER_RAD:  # the outline would not change
                break
    return T
