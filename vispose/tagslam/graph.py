"""The factor graph (GTSAM): tag-corner projection factors in raw fisheye pixels.

Variables: ``x(f)`` = ``world_T_cam`` of frame f; ``p(t)`` = ``tag_T_world`` of tag t (GTSAM's
``ReferenceFrameFactor`` wants the global-to-local transform); ``w(4t+k)`` the world position of
corner k of tag t, tied rigidly to the tag by ``ReferenceFrameFactorPoint3Pose3`` with its
tag-frame position ``l(4t+k)`` (pinned by a tight prior). Every detected corner is a native
``GenericProjectionFactorCal3Fisheye`` (Kannala-Brandt, exactly ``cv2.fisheye``) or
``GenericProjectionFactorCal3DS2`` (radtan pinhole without k3) on ``x(f)`` and ``w(4t+k)``, with a
Huber loss on ``pixel_noise``; other camera models use a ``CustomFactor`` through
``camera.project``. Known tags (the anchor) get pose priors; an optional smooth-motion prior
ties consecutive frames. Batch Levenberg-Marquardt; observations whose corner RMS exceeds
``drop_rms_px`` are dropped and the graph solved again; sigmas come from ``gtsam.Marginals``.
An indeterminate system does not abort: the offending variable is reported and removed.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.robust import huber_loss
from vispose.tagslam.ambiguity import inflate_ambiguous_frames
from vispose.tagslam.factors import pose3, prior_noise, projection_factory
from vispose.tagslam.graph_cov import add_covariances, indeterminate
from vispose.tagslam.newton import optimize
from vispose.tagslam.observations import Observations
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T
from vispose.typing import F64


@dataclass(frozen=True)
class GraphOptions:
    pixel_noise: float = 1.0  # corner detector noise (px)
    huber_k: float = 1.5  # Huber threshold in sigmas
    drop_rms_px: float = 3.0
    drop_single_corners: bool = True  # drop only the culprit corner when one corner explains the error
    motion_sigmas: tuple[float, float] | None = None  # (position m, rotation rad) per frame step
    corner_sigma_m: float = 1e-5  # rigidity of the printed tag
    max_iterations: int = 100
    gn_iterations: int = 25  # Gauss-Newton first (0: Levenberg-Marquardt only, as before)
    covariances: bool = True
    covariance_method: str = "auto"  # "auto" (Schur pass when possible) or "marginals" (one query per frame)


@dataclass
class GraphResult:
    world_T_cam: dict[int, F64]
    world_T_tag: dict[int, F64]
    residuals_px: F64  # (M, 4) corner reprojection errors of every observation (final poses; nan if unposed)
    used: NDArray[np.bool_]  # (M,) kept in the final graph
    corner_used: NDArray[np.bool_] | None = None  # (M, 4) corners kept (all 4 unless single corners were dropped)
    cam_cov: dict[int, F64] = field(default_factory=dict)  # 6x6 (rotation, translation) in the camera frame
    tag_cov: dict[int, F64] = field(default_factory=dict)  # 6x6 of world_T_tag in the tag frame
    obs_error: F64 | None = None  # (M,) GTSAM factor error of each observation's 4 corners
    prior_error: dict[int, float] = field(default_factory=dict)  # GTSAM error of each tag prior
    variance_factor: float = 1.0  # a-posteriori (sum (e / pixel_noise)^2 / dof); scales the covariances
    unconstrained: list[str] = field(default_factory=list)  # variables removed as indeterminate
    iterations: int = 0
    initial_error: float = 0.0
    final_error: float = 0.0


@dataclass(frozen=True)
class _Problem:
    obs: Observations
    camera: CameraModel
    known: Mapping[int, tuple[F64, F64, F64]]  # tag -> (world_T_tag, position_noise, rotation_noise)
    options: GraphOptions


def _build(
    prob: _Problem, use: NDArray[np.bool_], cams: dict[int, F64], tags: dict[int, F64], corner_use: NDArray[np.bool_]
) -> tuple[Any, Any, Any]:
    import gtsam
    from gtsam.symbol_shorthand import L, P, W, X

    o, opt = prob.obs, prob.options
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    pix = gtsam.noiseModel.Isotropic.Sigma(2, opt.pixel_noise)
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(opt.huber_k), pix)
    make = projection_factory(prob.camera, noise)
    factor_obs = []
    live_tags = sorted({int(t) for t in o.tag[use]} & set(tags))
    rigid = gtsam.noiseModel.Isotropic.Sigma(3, opt.corner_sigma_m)
    pinned = gtsam.noiseModel.Isotropic.Sigma(3, opt.corner_sigma_m * 1e-2)
    tag_size = {int(t): float(s) for t, s in zip(o.tag, o.size)}
    for t in live_tags:
        P_t = invert_T(tags[t])
        values.insert(P(t), pose3(P_t))
        corners = tag_corners_tag(tag_size[t])
        world = corners @ tags[t][:3, :3].T + tags[t][:3, 3]
        for k in range(4):
            values.insert(W(4 * t + k), world[k])
            values.insert(L(4 * t + k), corners[k])
            graph.add(gtsam.PriorFactorPoint3(L(4 * t + k), corners[k], pinned))
            graph.add(gtsam.ReferenceFrameFactorPoint3Pose3(W(4 * t + k), P(t), L(4 * t + k), rigid))
            factor_obs.append(-1)
            factor_obs.append(-1)
        if t in prob.known:
            T_known, pn, rn = prob.known[t]
            graph.add(gtsam.PriorFactorPose3(P(t), pose3(invert_T(T_known)), prior_noise(T_known, pn, rn)))
            factor_obs.append(-2 - t)  # a tag prior: decoded by solve_graph
    live_frames = sorted({int(f) for f in o.frame[use]} & set(cams))
    for f in live_frames:
        values.insert(X(f), pose3(cams[f]))
    for i in np.nonzero(use)[0]:
        f, t = int(o.frame[i]), int(o.tag[i])
        if f not in cams or t not in tags:
            continue
        for k in range(4):
            if corner_use[i, k]:
                graph.add(make(o.corners_uv[i, k], X(f), W(4 * t + k)))
                factor_obs.append(int(i))
    if opt.motion_sigmas is not None:
        sig = np.array([opt.motion_sigmas[1]] * 3 + [opt.motion_sigmas[0]] * 3)
        for a, b in itertools.pairwise(live_frames):
            step = gtsam.noiseModel.Diagonal.Sigmas(sig * np.sqrt(b - a))
            graph.add(gtsam.BetweenFactorPose3(X(a), X(b), gtsam.Pose3(), step))
            factor_obs.append(-1)
    return graph, values, np.asarray(factor_obs, dtype=np.int64)


#: Successive softenings of the corner ties tried on a numerically indeterminate tag (x3, x10, x30).
_SOFTER_TIES = (3.0, 10.0 / 3.0, 3.0)


def _optimize(
    prob: _Problem,
    use: NDArray[np.bool_],
    cams: dict[int, F64],
    tags: dict[int, F64],
    removed: list[str],
    corner_use: NDArray[np.bool_],
):
    """The graph optimized (and the problem it was built from); on an indeterminate system first
    soften the corner ties (:data:`_SOFTER_TIES`), then remove the named variable and retry.

    The corner ties are many orders of magnitude stiffer than a pixel, and a tag seen in a
    single frame (its tilt known from perspective alone) can then come out "indeterminate" from
    GTSAM's Cholesky although it is well determined (its Hessian is positive definite): it is a
    question of elimination order and rounding, not of information. Ties up to 30 times softer
    (0.3 mm by default, still a small fraction of a pixel's footprint) solve it.
    """

    soften = iter(_SOFTER_TIES)
    for _ in range(50):
        graph, values, factor_obs = _build(prob, use, cams, tags, corner_use)
        try:
            initial = graph.error(values)
            o = prob.options
            result, iterations = optimize(graph, values, o.max_iterations, 1e-7, o.gn_iterations)
            return prob, graph, result, factor_obs, iterations, initial
        except RuntimeError as exc:
            found = indeterminate(exc)
            if found is None:
                raise
            factor = next(soften, None) if found[0] == "tag" else None
            if factor is not None:
                sigma = prob.options.corner_sigma_m * factor
                prob = replace(prob, options=replace(prob.options, corner_sigma_m=sigma))
                continue
            kind, idx = found
            (cams if kind == "frame" else tags).pop(idx, None)
            removed.append(f"{kind} {idx}")
    raise RuntimeError("too many indeterminate variables")  # pragma: no cover


def _residuals(o: Observations, camera: CameraModel, cams: dict[int, F64], tags: dict[int, F64]) -> F64:
    """Corner reprojection errors ``(M, 4)`` in pixels (nan where the frame or tag has no pose)."""
    out = np.full((len(o), 4), np.nan)
    ok = np.array([int(f) in cams and int(t) in tags for f, t in zip(o.frame, o.tag)], dtype=bool)
    if not np.any(ok):
        return out
    idx = np.flatnonzero(ok)
    C = invert_T(np.stack([cams[int(f)] for f in o.frame[idx]]))
    Tt = np.stack([tags[int(t)] for t in o.tag[idx]])
    M = C @ Tt
    corners = tag_corners_tag(1.0)[None] * o.size[idx][:, None, None]
    pts = np.einsum("nij,nkj->nki", M[:, :3, :3], corners) + M[:, None, :3, 3]
    uv = camera.project(pts.reshape(-1, 3)).reshape(-1, 4, 2)
    out[idx] = np.linalg.norm(uv - o.corners_uv[idx], axis=2)
    return out


def solve_graph(
    obs: Observations,
    camera: CameraModel,
    init_cams: Mapping[int, F64],
    init_tags: Mapping[int, F64],
    known: Mapping[int, tuple[F64, F64, F64]],
    options: GraphOptions | None = None,
) -> GraphResult:
    """Optimize camera and tag poses; see the module docstring."""
    from gtsam.symbol_shorthand import P, X

    opt = options or GraphOptions()
    prob = _Problem(obs, camera, known, opt)
    cams = {int(f): np.asarray(T) for f, T in init_cams.items()}
    tags = {int(t): np.asarray(T) for t, T in init_tags.items()}
    use = np.array([int(f) in cams and int(t) in tags for f, t in zip(obs.frame, obs.tag)], dtype=bool)
    removed: list[str] = []
    total_iter = 0
    initial_error = None
    corner_use = np.ones((len(obs), 4), dtype=bool)
    for rnd in range(2):
        prob, graph, result, factor_obs, iters, err0 = _optimize(prob, use, cams, tags, removed, corner_use)
        total_iter += iters
        initial_error = err0 if initial_error is None else initial_error
        cams = {f: result.atPose3(X(f)).matrix() for f in cams if result.exists(X(f))}
        tags = {t: invert_T(result.atPose3(P(t)).matrix()) for t in tags if result.exists(P(t))}
        res = _residuals(obs, camera, cams, tags)
        with np.errstate(invalid="ignore"):
            rms = np.sqrt(np.mean(res**2, axis=1)) if len(obs) else np.zeros(0)
        bad = use & ~(rms <= opt.drop_rms_px)
        if rnd == 1 or not np.any(bad):
            break
        if opt.drop_single_corners:
            # one displaced corner explains the error: drop that corner only, keep the other three
            worst = np.argmax(np.nan_to_num(res, nan=np.inf), axis=1)
            others = np.sort(np.nan_to_num(res, nan=np.inf), axis=1)[:, :3]
            single = bad & (np.sqrt(np.mean(others**2, axis=1)) <= 0.5 * opt.drop_rms_px)
            corner_use[np.flatnonzero(single), worst[single]] = False
            bad &= ~single
        use = use & ~bad
        # frames / tags left without observations have nothing to pin them: drop them
        for f in [f for f in cams if not np.any(use & (obs.frame == f))]:
            cams.pop(f)
            removed.append(f"frame {f} (all observations rejected)")
        for t in [t for t in tags if not (np.any(use & (obs.tag == t)) or t in known)]:
            tags.pop(t)
            removed.append(f"tag {t} (all observations rejected)")
    residuals = _residuals(obs, camera, cams, tags)
    obs_error = np.nansum(np.where(corner_use, huber_loss(residuals / opt.pixel_noise, opt.huber_k), 0.0), axis=1)
    prior_error = {-2 - int(i): float(graph.at(j).error(result)) for j, i in enumerate(factor_obs) if i <= -2}
    out = GraphResult(
        cams,
        tags,
        residuals,
        use & np.array([int(f) in cams and int(t) in tags for f, t in zip(obs.frame, obs.tag)], dtype=bool),
        corner_used=corner_use,
        obs_error=obs_error,
        prior_error=prior_error,
        unconstrained=removed,
        iterations=total_iter,
        initial_error=float(initial_error or 0.0),
        final_error=float(graph.error(result)),
    )
    if opt.covariances and (cams or tags):
        add_covariances(out, graph, result, factor_obs, obs, opt)
        inflate_ambiguous_frames(out, obs, camera, opt.pixel_noise)  # a pose's other IPPE minima
    return out


__all__ = ["GraphOptions", "GraphResult", "solve_graph"]
