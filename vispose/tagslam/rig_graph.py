"""The one tag-SLAM graph (GTSAM) and solver, for every front-end: a :class:`RigProblem`
(:mod:`vispose.tagslam.problem`: an image folder is one camera that is the rig) solved by
:func:`solve_rig`: one robust loop, one policy for an indeterminate system, one Gauss-Newton
driver (:func:`vispose.tagslam.newton.optimize`); the graph is built by
:func:`vispose.tagslam.rig_build.build_rig_graph`, its GTSAM keys are
:func:`~vispose.tagslam.problem.graph_symbols` and :func:`~vispose.tagslam.problem.moving_keys`.

Variables (GTSAM symbols):

* ``x(s)``: ``map_T_rig`` of the moving body at stamp ``s``;
* ``e(c)``: ``rig_T_cam`` of a camera whose extrinsic is estimated (no prior, or a prior looser than
  :data:`FIXED_SIGMA`), with ``y(16 s + c)`` = ``map_T_cam`` tied to ``x(s) * e(c)`` by
  :func:`~vispose.tagslam.factors.rig_tie`; a camera with a tight prior is a constant ``body_P_sensor`` of its projection
  factors on ``x(s)``;
* ``p(t)`` = ``tag_T_map`` (GTSAM's ``ReferenceFrameFactor`` wants the global-to-local
  transform), with the four corner points ``w(4t+k)`` tied rigidly to it through their tag-frame
  positions ``l(4t+k)`` (pinned by a tight prior); the factors are :mod:`vispose.tagslam.factors`;
* ``b(k)``: ``map_T_body`` of a static body whose tags have a prior place on it (boards, listed tags),
  tied to each such tag by :func:`~vispose.tagslam.factors.body_tie`; its ``pose`` in the config is a prior on it.
* other moving bodies (``RigProblem.moving``): a tag on one has ``p(t)`` = ``tag_T_body`` and its
  corners ``w`` in that body's frame (its ``body_T_tag`` prior a prior on ``p(t)``); per (body
  ``k``, stamp ``s``) seen, ``d(NMOV s + k)`` = ``map_T_body`` and ``r(NMOV s + k)`` =
  ``body_T_rig``, tied by ``x(s) = d r`` (:func:`~vispose.tagslam.factors.rig_tie`); the
  projection factors of its tags are on ``r`` (a constant extrinsic) or on
  ``v(NCAM (NMOV s + k) + c)`` = ``body_T_cam`` tied by ``v = r e(c)``: the chain
  ``map_T_rig(s) rig_T_cam`` against ``map_T_body(s) body_T_tag``; a body's fake odometry
  and odometry (``RigProblem.moving_odometry``) link its ``d`` of consecutive stamps, posing it
  where it is not seen too (:func:`~vispose.tagslam.rig_build.build_rig_graph`).

Corner factors: native fisheye / radtan projection (or ``CustomFactor``) with ``pixel_noise``,
optionally robust (Huber), and observations above ``drop_rms_px`` dropped and re-solved; tag
priors (known tags, a folder's anchor), odometry links (a bag's odometry, a folder's motion prior)
and surveyed measurements.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.tagslam.covariance import rig_covariances
from vispose.tagslam.geometry import project_corners
from vispose.tagslam.newton import NewtonStep, indeterminate, optimize
from vispose.tagslam.problem import (
    FIXED_SIGMA,
    LOOSE_SIGMA,
    MAX_DAMPED,
    NMOV,
    RigOptions,
    RigProblem,
    RigResult,
    RigState,
    graph_symbols,
    moving_keys,
)
from vispose.tagslam.rig_build import Meta, build_rig_graph
from vispose.tagslam.tagslam_config import PosePrior
from vispose.transforms import invert_T
from vispose.typing import F64


def _read_state(result: Any, st: RigState, prob: RigProblem) -> RigState:
    B, E, _, P, _, X, _ = graph_symbols()
    rig = {s: result.atPose3(X(s)).matrix() for s in st.map_T_rig if result.exists(X(s))}
    tags = {t: invert_T(result.atPose3(P(t)).matrix()) for t in st.map_T_tag if result.exists(P(t))}
    bodies = {k: result.atPose3(B(k)).matrix() if result.exists(B(k)) else T for k, T in st.map_T_body.items()}
    ext = {c: result.atPose3(E(c)).matrix() if result.exists(E(c)) else T for c, T in st.rig_T_cam.items()}
    on_bodies = {t: invert_T(result.atPose3(P(t)).matrix()) for t in st.body_T_tag if result.exists(P(t))}
    moving = {
        ks: result.atPose3(moving_keys(*ks)[0]).matrix() for ks in st.map_T_moving if result.exists(moving_keys(*ks)[0])
    }
    return RigState(rig, tags, bodies, ext, on_bodies, moving)


def rig_residuals(prob: RigProblem, st: RigState) -> list[F64]:
    """Corner reprojection errors ``(M_c, 4)`` per camera (nan where a pose is missing)."""
    out = []
    for c, o in enumerate(prob.obs):
        res = np.full((len(o), 4), np.nan)
        at = [
            st.tag_at(prob, int(t), int(f)) if int(f) in st.map_T_rig and c in st.rig_T_cam else None
            for f, t in zip(o.frame, o.tag)
        ]
        ok = np.array([T is not None for T in at], dtype=bool)
        if np.any(ok):
            idx = np.flatnonzero(ok)
            cam = invert_T(np.stack([st.map_T_rig[int(f)] @ st.rig_T_cam[c] for f in o.frame[idx]]))
            cam_T_tag = cam @ np.stack([T for T in at if T is not None])
            uv, _ = project_corners(prob.cameras[c], cam_T_tag, o.size[idx])
            res[idx] = np.linalg.norm(uv - o.corners_uv[idx], axis=2)
        out.append(res)
    return out


def _loose_dims(prob: RigProblem, values: Any) -> list[tuple[int, list[int]]]:
    """The tangent directions (rotation 0-2, translation 3-5) of tag and body poses that only a
    loose prior holds (sigma above :data:`LOOSE_SIGMA`): where they leave the information matrix
    too ill-conditioned for Cholesky, :class:`~vispose.tagslam.newton.NewtonStep` damps them and
    corrects the step exactly. At most ``MAX_DAMPED`` (one extra solve each), else none."""
    B, _, _, P, _, _, _ = graph_symbols()

    def dims(pr: PosePrior) -> list[int]:
        rot = [0, 1, 2] if float(np.max(pr.rotation_noise)) > LOOSE_SIGMA else []
        return rot + ([3, 4, 5] if float(np.max(pr.position_noise)) > LOOSE_SIGMA else [])

    out = []
    for t, (k, pr) in sorted(prob.tag_body.items()):
        if values.exists(P(t)) and values.exists(B(k)) and dims(pr):
            out.append((int(P(t)), dims(pr)))
    for t, pr in sorted(prob.tag_prior.items()):
        if values.exists(P(t)) and dims(pr):
            out.append((int(P(t)), dims(pr)))
    for k, pr in sorted(prob.body_prior.items()):
        if values.exists(B(k)) and dims(pr):
            out.append((int(B(k)), dims(pr)))
    return out if sum(len(d) for _, d in out) <= MAX_DAMPED else []


def _describe(key: int, dims: list[int]) -> str:
    import gtsam

    sym = gtsam.Symbol(key)
    what = {"p": "tag", "b": "body"}.get(chr(sym.chr()), chr(sym.chr()))
    parts = [n for n, ds in (("rotation", {0, 1, 2}), ("position", {3, 4, 5})) if ds & set(dims)]
    return f"{what} {sym.index()} {' and '.join(parts)}"


#: Successive softenings of the corner ties tried on a numerically indeterminate tag (x3, x10, x30).
SOFTER_TIES = (3.0, 10.0 / 3.0, 3.0)


@dataclass
class _Solved:
    graph: Any
    result: Any
    meta: Meta
    iterations: int
    step: NewtonStep
    initial_error: float
    options: RigOptions  # with the corner ties as softened


class IndeterminateMap(VisposeError, RuntimeError):
    """More variables GTSAM calls indeterminate than the solve removes one at a time (a
    RuntimeError too: amnesia's per-stamp solve leaves that stamp without a pose)."""


def _solve_once(
    prob: RigProblem,
    st: RigState,
    use: list[NDArray[np.bool_]],
    opt: RigOptions,
    removed: list[str],
    corner_use: list[NDArray[np.bool_]] | None = None,
    stop_below: float = -math.inf,
) -> _Solved:
    """The graph optimized. On an indeterminate system (GTSAM's Cholesky) the one policy: a tag
    first gets softer corner ties (:data:`SOFTER_TIES`), then the variable named is removed
    (reported in ``removed``) and the graph solved again.

    The corner ties are many orders of magnitude stiffer than a pixel, and a tag seen in a
    single frame (its tilt known from perspective alone) can then come out "indeterminate"
    although it is well determined (its Hessian is positive definite): a question of elimination
    order and rounding, not of information. Ties up to 30 times softer (0.3 mm by default, still a
    small fraction of a pixel's footprint) solve it. Directions held only by a loose prior are
    damped by :class:`~vispose.tagslam.newton.NewtonStep` instead (:func:`_loose_dims`).
    """
    soften = iter(SOFTER_TIES)
    if corner_use is not None and all(np.all(c) for c in corner_use):
        corner_use = None  # every corner kept: no per-corner test while building
    for _ in range(50):
        graph, values, meta = build_rig_graph(prob, st, use, opt, corner_use)
        step = NewtonStep(graph, _loose_dims(prob, values))
        try:
            tol, gn = (
                (opt.relative_tol, opt.gn_iterations)
                if opt.huber_k is None
                else (opt.robust_relative_tol, opt.robust_gn_iterations)
            )
            result, iters, initial = optimize(graph, values, opt.max_iterations, tol, gn, step, stop_below)
            return _Solved(graph, result, meta, iters, step, initial, opt)
        except RuntimeError as exc:
            found = indeterminate(exc)
            if found is None:
                raise
            kind, idx = found
            factor = next(soften, None) if kind == "tag" else None
            if factor is not None:
                opt = replace(opt, corner_sigma_m=opt.corner_sigma_m * factor)
                continue
            if kind == "moving":  # a moving body at one stamp: that pose leaves, its observations unused
                k, s = idx % NMOV, idx // NMOV
                st.map_T_moving.pop((k, s), None)
                removed.append(f"{prob.moving[k]} at stamp {s}")
                continue
            (st.map_T_rig if kind == "frame" else st.map_T_tag).pop(idx, None)
            removed.append(f"{'stamp' if kind == 'frame' else 'tag'} {idx}")
            if kind == "tag":
                _drop_orphaned_stamps(prob, st, use, removed)
    raise IndeterminateMap(
        f"the solve removed {len(removed)} indeterminate variables one at a time and more remain"
        f" ({', '.join(removed[:4])}, ...)",
        hint="part of the map is held by no prior: give a body a pose, or tags poses on it",
    )


def _single_corners(
    bad: NDArray[np.bool_], res: F64, drop_rms_px: float
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The rejected observations one displaced corner explains (the other three within half the
    threshold): their indices and that corner of each."""
    r = np.nan_to_num(res, nan=np.inf)
    others = np.sort(r, axis=1)[:, :3]
    single = bad & (np.sqrt(np.mean(others**2, axis=1)) <= 0.5 * drop_rms_px)
    idx = np.flatnonzero(single)
    return idx, np.argmax(r, axis=1)[idx]


def _drop_orphaned_stamps(prob: RigProblem, st: RigState, use: list[NDArray[np.bool_]], removed: list[str]) -> None:
    """Stamps whose every used observation is of a tag no longer posed (removed as indeterminate)
    leave the graph too, unless odometry or a carried prior holds them: else their pose would be a
    variable no factor touches, kept at its initial value (amnesia's one-tag stamps)."""
    held = {s for a, b, _, _ in prob.odometry for s in (a, b)} | set(prob.rig_prior)
    seen = {
        int(f)
        for o, u in zip(prob.obs, use)
        for f, t in zip(o.frame[u], o.tag[u])
        if st.tag_at(prob, int(t), int(f)) is not None
    }
    for s in [s for s in st.map_T_rig if s not in seen and s not in held]:
        st.map_T_rig.pop(s)
        removed.append(f"stamp {s} (its only tags indeterminate)")


def _left_without_observations(
    prob: RigProblem, st: RigState, use: list[NDArray[np.bool_]], removed: list[str]
) -> None:
    """Stamps and tags whose every observation was rejected leave the graph: said so in ``removed``
    (a stamp odometry still holds stays, the rig's or a moving body's)."""
    stamps = {int(f) for o, u in zip(prob.obs, use) for f in o.frame[u]}
    stamps |= {s for a, b, _, _ in prob.odometry for s in (a, b)}
    for s in [s for s in st.map_T_rig if s not in stamps]:
        st.map_T_rig.pop(s)
        removed.append(f"stamp {s} (all observations rejected)")
    tags = {int(t) for o, u in zip(prob.obs, use) for t in o.tag[u]}
    for poses in (st.map_T_tag, st.body_T_tag):
        for t in [t for t in poses if t not in tags]:
            poses.pop(t)
            removed.append(f"tag {t} (all observations rejected)")
    seen = {
        (k, int(f))
        for o, u in zip(prob.obs, use)
        for f, t in zip(o.frame[u], o.tag[u])
        if (k := prob.moving_of(int(t))) is not None
    }
    seen |= {(k, s) for k, links in prob.moving_odometry.items() for a, b, _, _ in links for s in (a, b)}
    for k, s in [ks for ks in st.map_T_moving if ks not in seen]:
        st.map_T_moving.pop((k, s))
        removed.append(f"{prob.moving[k]} at stamp {s} (all observations rejected)")


def _check_rejection(
    use: list[NDArray[np.bool_]], bad: list[NDArray[np.bool_]], res: list[F64], drop_rms_px: float
) -> None:
    """Rejection is for outliers: a threshold that would drop half the used observations or more
    (one below the corners' own scatter) is refused in one line, before the graph loses them."""
    n_use, n_bad = sum(int(u.sum()) for u in use), sum(int(b.sum()) for b in bad)
    if n_use and 2 * n_bad >= n_use:
        rms = float(np.sqrt(np.nanmean(np.concatenate([r[u].ravel() for r, u in zip(res, use)]) ** 2)))
        raise VisposeError(
            f"--drop-rms {drop_rms_px:g} px would reject {n_bad} of {n_use} observations (corner RMS {rms:.3f} px)",
            hint="it rejects outliers: give it above the corners' scatter, 3 px by default",
        )


def solve_rig(
    prob: RigProblem, init: RigState, options: RigOptions | None = None, stop_below: float = -math.inf
) -> RigResult:
    """Optimize the rig, tags, bodies and extrinsics; see the module docstring. The one robust
    loop: with a Huber loss, plain least squares first; then the solve, and with ``drop_rms_px``
    one more solve without the observations whose corner RMS is above it (with
    ``drop_single_corners`` only the culprit corner where one corner explains the error).
    ``stop_below`` (a single plain solve only: no Huber, no ``drop_rms_px``): the state at the
    first iterate whose graph error is below it, for a caller asking only whether the optimum's
    errors are below that bound (:func:`vispose.tagslam.newton.optimize`)."""
    opt = options or RigOptions()
    if opt.huber_k is not None or opt.drop_rms_px is not None:
        stop_below = -math.inf
    st = RigState(
        dict(init.map_T_rig),
        dict(init.map_T_tag),
        dict(init.map_T_body),
        dict(init.rig_T_cam),
        dict(init.body_T_tag),
        dict(init.map_T_moving),
    )
    # the observations the initial values pose (the others are not in the graph; not "rejected")
    use = [
        np.array(
            [int(f) in st.map_T_rig and st.tag_at(prob, int(t), int(f)) is not None for f, t in zip(o.frame, o.tag)],
            dtype=bool,
        )
        & (c in st.rig_T_cam)
        for c, o in enumerate(prob.obs)
    ]
    corner_use = [np.ones((len(o), 4), dtype=bool) for o in prob.obs]
    removed: list[str] = []
    iters_total = 0
    initial_error: float | None = None
    if opt.huber_k is not None:
        # plain least squares first: from initial values still pixels off (cameras placed through
        # prior extrinsics), Huber down-weights whole cameras and leaves rarely seen tags
        # indeterminate; from the least-squares optimum it only has the outliers left to discount
        ls = _solve_once(prob, st, use, replace(opt, huber_k=None), removed, corner_use)
        iters_total, initial_error = ls.iterations, ls.initial_error
        opt = replace(opt, corner_sigma_m=ls.options.corner_sigma_m)
        st = _read_state(ls.result, st, prob)
    for rnd in range(2):
        solved = _solve_once(prob, st, use, opt, removed, corner_use, stop_below)
        opt = solved.options
        iters_total += solved.iterations
        initial_error = solved.initial_error if initial_error is None else initial_error
        st = _read_state(solved.result, st, prob)
        res = rig_residuals(prob, st)
        if opt.drop_rms_px is None or rnd == 1:
            break
        with np.errstate(invalid="ignore"):
            bad = [u & ~(np.sqrt(np.mean(r**2, axis=1)) <= opt.drop_rms_px) for u, r in zip(use, res)]
        if not any(np.any(b) for b in bad):
            break
        if opt.drop_single_corners:
            for c, (b, r) in enumerate(zip(bad, res)):
                idx, corner = _single_corners(b, r, opt.drop_rms_px)
                corner_use[c][idx, corner] = False
                b[idx] = False
        _check_rejection(use, bad, res, opt.drop_rms_px)
        use = [u & ~b for u, b in zip(use, bad)]
        _left_without_observations(prob, st, use, removed)
    graph, result, step = solved.graph, solved.result, solved.step
    out = RigResult(st, [u & np.all(np.isfinite(r), axis=1) for u, r in zip(use, res)], res)
    out.unconstrained, out.iterations, out.final_error = removed, iters_total, float(graph.error(result))
    out.corner_used, out.initial_error = corner_use, float(initial_error or 0.0)
    out.graph, out.optimum = graph, result
    out.factor_errors = _factor_errors(graph, result, solved.meta)
    out.tag_prior_error = {
        i: float(graph.at(j).error(result)) for j, (k, _, _, i) in enumerate(solved.meta) if k == "tag_prior"
    }
    if step.active:
        out.damped = [_describe(k, d) for k, d in step.damped]
    if opt.covariances and graph.size():  # an empty graph: every stamp and tag left it (removed)
        rig_covariances(out, graph, result, prob, step, opt.pixel_noise)
    return out


def _factor_errors(graph: Any, result: Any, meta: Meta) -> list[tuple[str, int, int, float]]:
    """Errors summed per observation (4 corner factors) plus extrinsic priors: for error_map.txt."""
    errs: dict[tuple[str, int, int, int], float] = {}
    for j, (kind, c, s, i) in enumerate(meta):
        if kind in ("proj", "extrinsic"):
            key = (kind, c, s, i)
            errs[key] = errs.get(key, 0.0) + float(graph.at(j).error(result))
    return [(kind, c, i if kind == "proj" else s, e) for (kind, c, s, i), e in errs.items()]


def tag_ids(prob: RigProblem) -> list[int]:
    return sorted({int(t) for o in prob.obs for t in o.tag})


def initial_bodies(prob: RigProblem, map_T_tag: Mapping[int, F64]) -> dict[int, F64]:
    """``map_T_body`` of each body with placed tags: its prior, else from its most-seen mapped tag."""
    tags, n = np.unique(np.concatenate([o.tag for o in prob.obs] or [np.zeros(0, np.int64)]), return_counts=True)
    counts = dict(zip(tags.tolist(), n.tolist()))
    out = {k: pr.T for k, pr in prob.body_prior.items()}
    for t, (k, prior) in sorted(prob.tag_body.items(), key=lambda kv: -counts.get(kv[0], 0)):
        if k not in out and t in map_T_tag:
            out[k] = map_T_tag[t] @ invert_T(prior.T)
    return out


__all__ = ["FIXED_SIGMA", "RigOptions", "RigProblem", "RigResult", "RigState", "build_rig_graph", "solve_rig"]
