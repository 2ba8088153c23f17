"""The factor graph of a camera rig (GTSAM): several cameras, static bodies, boards, extrinsics.

Variables (GTSAM symbols):

* ``x(s)``: ``map_T_rig`` of the moving body at stamp ``s``;
* ``e(c)``: ``rig_T_cam`` of a camera whose extrinsic is estimated (no prior, or a prior looser than
  :data:`FIXED_SIGMA`), with ``y(16 s + c)`` = ``map_T_cam`` tied to ``x(s) * e(c)`` by
  :func:`~vispose.tagslam.factors.rig_tie`; a camera with a tight prior is a constant ``body_P_sensor`` of its projection
  factors on ``x(s)``;
* ``p(t)`` = ``tag_T_map``, with the four corner points ``w(4t+k)`` tied rigidly to it (as in
  :mod:`vispose.tagslam.graph`; the factors are :mod:`vispose.tagslam.factors`);
* ``b(k)``: ``map_T_body`` of a static body whose tags have a prior place on it (boards, listed tags),
  tied to each such tag by :func:`~vispose.tagslam.factors.body_tie`; its ``pose`` in the config is a prior on it.

Corner factors: native fisheye / radtan projection (or ``CustomFactor``) with ``pixel_noise``,
optionally robust (Huber), and observations above ``drop_rms_px`` dropped and re-solved.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.tagslam.factors import body_tie, pose3, prior_noise, projection_factory, rig_tie, sqrt_info_noise
from vispose.tagslam.graph_cov import indeterminate
from vispose.tagslam.newton import NewtonStep, optimize
from vispose.tagslam.observations import Observations
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.tagslam.tagslam_config import Measurement, PosePrior
from vispose.transforms import invert_T
from vispose.typing import F64

#: prior sigmas at or below this (m, rad) make an extrinsic a constant
FIXED_SIGMA = 1e-5
#: prior sigmas above this (m, rad) hold a direction loosely: damped when the system is ill-conditioned
LOOSE_SIGMA = 1e-3
_MAX_DAMPED = 12
_NCAM = 16


@dataclass(frozen=True)
class RigOptions:
    pixel_noise: float = 1.0
    huber_k: float | None = None  # None: plain least squares (TagSLAM's choice)
    drop_rms_px: float | None = None  # reject observations above this RMS and solve again
    corner_sigma_m: float = 1e-5
    pin_ratio: float = 1e-2  # the corners' tag-frame positions pinned at corner_sigma_m * pin_ratio
    tie_sigma: float = 1e-4  # rig/camera tie (m, rad): tighter makes GTSAM call the system indeterminate
    max_iterations: int = 100
    relative_tol: float = 1e-7
    robust_relative_tol: float = 1e-6  # Huber rounds: Gauss-Newton on a Huber loss converges linearly,
    robust_gn_iterations: int = 60  # so more, looser steps rather than GTSAM's slow Levenberg-Marquardt
    gn_iterations: int = 25
    covariances: bool = True


@dataclass
class RigProblem:
    obs: list[Observations]  # per camera; ``frame`` = stamp index
    cameras: list[CameraModel]
    fixed: dict[int, F64]  # camera -> constant rig_T_cam
    free: dict[int, tuple[F64, F64] | None]  # camera -> extrinsic prior (rig_T_cam, sqrt-information) or None
    tag_body: dict[int, tuple[int, PosePrior]]  # tag -> (body, body_T_tag prior)
    body_prior: dict[int, PosePrior]  # body -> map_T_body prior
    tag_prior: dict[int, PosePrior] = field(default_factory=dict)  # tag -> map_T_tag prior (loose tags)
    measurements: list[Measurement] = field(default_factory=list)
    odometry: list[tuple[int, int, F64, F64]] = field(default_factory=list)  # stamp a, b, body_a_T_body_b, sigmas
    # hook (vispose.tagslam.amnesia): stamp -> (map_T_rig, 6x6 sqrt-information, rotation first), a prior
    rig_prior: dict[int, tuple[F64, F64]] = field(default_factory=dict)


@dataclass
class RigState:
    map_T_rig: dict[int, F64]
    map_T_tag: dict[int, F64]
    map_T_body: dict[int, F64]
    rig_T_cam: dict[int, F64]  # every camera (fixed ones included)


@dataclass
class RigResult:
    state: RigState
    used: list[NDArray[np.bool_]]  # per camera (M_c,)
    residuals_px: list[F64]  # per camera (M_c, 4)
    rig_cov: dict[int, F64] = field(default_factory=dict)
    tag_cov: dict[int, F64] = field(default_factory=dict)  # world_T_tag, tag frame (rotation first)
    extrinsic_cov: dict[int, F64] = field(default_factory=dict)
    factor_errors: list[tuple[str, int, int, float]] = field(default_factory=list)  # kind, cam/-1, stamp, err
    unconstrained: list[str] = field(default_factory=list)
    iterations: int = 0
    final_error: float = 0.0
    damped: list[str] = field(default_factory=list)  # loose prior directions the solver damped (and corrected)


def _keys() -> Any:
    from gtsam.symbol_shorthand import B, E, L, P, W, X, Y

    return B, E, L, P, W, X, Y


def _measurement_factor(m: Measurement) -> Any:
    """A surveyed distance / coordinate on corner points ``w`` (corner -1: the mean of all four)."""
    import gtsam

    _, _, _, _, W, _, _ = _keys()
    groups = [[W(4 * t + k) for k in (range(4) if c < 0 else [c])] for t, c in zip(m.tags, m.corners)]
    keys = [k for g in groups for k in g]
    direction = np.asarray(m.direction)

    def error(this: Any, values: Any, H: Any) -> F64:
        pts = [np.mean([values.atPoint3(k) for k in g], axis=0) for g in groups]
        if m.kind == "distance":
            d = pts[0] - pts[1]
            n = max(float(np.linalg.norm(d)), 1e-12)
            grads = [d / n, -d / n]
            r = n - m.length
        else:
            grads = [direction]
            r = float(direction @ pts[0]) - m.length
        if H is not None:
            j = 0
            for g, grad in zip(groups, grads):
                for _ in g:
                    H[j] = (grad / len(g)).reshape(1, 3)
                    j += 1
        return np.array([r])

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, m.noise), keys, error)


def _add_tags(graph: Any, values: Any, prob: RigProblem, st: RigState, opt: RigOptions, live: set[int]) -> None:
    import gtsam

    B, _, L, P, W, _, _ = _keys()
    rigid = gtsam.noiseModel.Isotropic.Sigma(3, opt.corner_sigma_m)
    pinned = gtsam.noiseModel.Isotropic.Sigma(3, opt.corner_sigma_m * opt.pin_ratio)
    sizes = {int(t): float(s) for o in prob.obs for t, s in zip(o.tag, o.size)}
    bodies_used: set[int] = set()
    for t in sorted(live):
        T = st.map_T_tag[t]
        values.insert(P(t), pose3(invert_T(T)))
        corners = tag_corners_tag(sizes[t])
        world = corners @ T[:3, :3].T + T[:3, 3]
        for k in range(4):
            values.insert(W(4 * t + k), world[k])
            values.insert(L(4 * t + k), corners[k])
            graph.add(gtsam.PriorFactorPoint3(L(4 * t + k), corners[k], pinned))
            graph.add(gtsam.ReferenceFrameFactorPoint3Pose3(W(4 * t + k), P(t), L(4 * t + k), rigid))
        if t in prob.tag_body and prob.tag_body[t][0] in st.map_T_body:
            k_body, prior = prob.tag_body[t]
            graph.add(body_tie(prior.T, prior.position_noise, prior.rotation_noise, P(t), B(k_body)))
            bodies_used.add(k_body)
        if t in prob.tag_prior:
            pr = prob.tag_prior[t]
            noise = prior_noise(pr.T, pr.position_noise, pr.rotation_noise)
            graph.add(gtsam.PriorFactorPose3(P(t), pose3(invert_T(pr.T)), noise))
    for m in prob.measurements:
        if all(t in live for t in m.tags):
            graph.add(_measurement_factor(m))
    for k_body in sorted(bodies_used):
        values.insert(B(k_body), pose3(st.map_T_body[k_body]))
        if k_body in prob.body_prior:
            pr = prob.body_prior[k_body]
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.concatenate([pr.rotation_noise, pr.position_noise]))
            graph.add(gtsam.PriorFactorPose3(B(k_body), pose3(pr.T), noise))


def build_rig_graph(
    prob: RigProblem, st: RigState, use: list[NDArray[np.bool_]], opt: RigOptions
) -> tuple[Any, Any, list[tuple[str, int, int, int]]]:
    """The graph, its initial values and, per factor, ``(kind, camera, stamp, observation)``."""
    import gtsam

    _, E, _, _, W, X, Y = _keys()
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    pix = gtsam.noiseModel.Isotropic.Sigma(2, opt.pixel_noise)
    noise = (
        pix
        if opt.huber_k is None
        else gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(opt.huber_k), pix)
    )
    live_tags = {int(t) for o, u in zip(prob.obs, use) for t in o.tag[u]} & set(st.map_T_tag)
    _add_tags(graph, values, prob, st, opt, live_tags)
    n_setup = graph.size()
    meta: list[tuple[str, int, int, int]] = [("setup", -1, 0, -1)] * n_setup
    stamps = sorted({int(f) for o, u in zip(prob.obs, use) for f in o.frame[u]} & set(st.map_T_rig))
    odom = [(a, b, d, sg) for a, b, d, sg in prob.odometry if a in st.map_T_rig and b in st.map_T_rig]
    for s in sorted(set(stamps) | {s for a, b, _, _ in odom for s in (a, b)}):
        values.insert(X(s), pose3(st.map_T_rig[s]))
    for k, (T, R) in sorted(prob.rig_prior.items()):  # hook: amnesia's prior from the previous stamp
        if k in st.map_T_rig and values.exists(X(k)):
            graph.add(gtsam.PriorFactorPose3(X(k), pose3(T), sqrt_info_noise(R)))
            meta.append(("rig_prior", -1, k, -1))
    for a, b, d, sg in odom:
        graph.add(gtsam.BetweenFactorPose3(X(a), X(b), pose3(d), gtsam.noiseModel.Diagonal.Sigmas(sg)))
        meta.append(("odom", -1, a, -1))
    for c, rig_T_cam in st.rig_T_cam.items():
        if c in prob.free:
            values.insert(E(c), pose3(rig_T_cam))
            prior = prob.free[c]
            if prior is not None:
                graph.add(gtsam.PriorFactorPose3(E(c), pose3(prior[0]), sqrt_info_noise(prior[1])))
                meta.append(("extrinsic", c, 0, -1))
    for c, o in enumerate(prob.obs):
        if c not in st.rig_T_cam:
            continue
        bps = None if c in prob.free else pose3(prob.fixed[c])
        make = projection_factory(prob.cameras[c], noise, bps)
        cam_stamps: set[int] = set()
        for i in np.flatnonzero(use[c]):
            s, t = int(o.frame[i]), int(o.tag[i])
            if s not in st.map_T_rig or t not in live_tags:
                continue
            pose_key = X(s) if bps is not None else Y(_NCAM * s + c)
            cam_stamps.add(s)
            for k in range(4):
                graph.add(make(o.corners_uv[i, k], pose_key, W(4 * t + k)))
                meta.append(("proj", c, s, int(i)))
        if c in prob.free:
            for s in sorted(cam_stamps):
                values.insert(Y(_NCAM * s + c), pose3(st.map_T_rig[s] @ st.rig_T_cam[c]))
                graph.add(rig_tie(opt.tie_sigma, X(s), E(c), Y(_NCAM * s + c)))
                meta.append(("tie", c, s, -1))
    return graph, values, meta


def _read_state(result: Any, st: RigState, prob: RigProblem) -> RigState:
    B, E, _, P, _, X, _ = _keys()
    rig = {s: result.atPose3(X(s)).matrix() for s in st.map_T_rig if result.exists(X(s))}
    tags = {t: invert_T(result.atPose3(P(t)).matrix()) for t in st.map_T_tag if result.exists(P(t))}
    bodies = {k: result.atPose3(B(k)).matrix() if result.exists(B(k)) else T for k, T in st.map_T_body.items()}
    ext = {c: result.atPose3(E(c)).matrix() if result.exists(E(c)) else T for c, T in st.rig_T_cam.items()}
    return RigState(rig, tags, bodies, ext)


def rig_residuals(prob: RigProblem, st: RigState) -> list[F64]:
    """Corner reprojection errors ``(M_c, 4)`` per camera (nan where a pose is missing)."""
    out = []
    for c, o in enumerate(prob.obs):
        res = np.full((len(o), 4), np.nan)
        ok = np.array(
            [int(f) in st.map_T_rig and int(t) in st.map_T_tag and c in st.rig_T_cam for f, t in zip(o.frame, o.tag)],
            dtype=bool,
        )
        if np.any(ok):
            idx = np.flatnonzero(ok)
            cam = invert_T(np.stack([st.map_T_rig[int(f)] @ st.rig_T_cam[c] for f in o.frame[idx]]))
            M = cam @ np.stack([st.map_T_tag[int(t)] for t in o.tag[idx]])
            corners = tag_corners_tag(1.0)[None] * o.size[idx][:, None, None]
            pts = np.einsum("nij,nkj->nki", M[:, :3, :3], corners) + M[:, None, :3, 3]
            uv = prob.cameras[c].project(pts.reshape(-1, 3)).reshape(-1, 4, 2)
            res[idx] = np.linalg.norm(uv - o.corners_uv[idx], axis=2)
        out.append(res)
    return out


def _loose_dims(prob: RigProblem, values: Any) -> list[tuple[int, list[int]]]:
    """The tangent directions (rotation 0-2, translation 3-5) of tag and body poses that only a
    loose prior holds (sigma above :data:`LOOSE_SIGMA`): where they leave the information matrix
    too ill-conditioned for Cholesky, :class:`~vispose.tagslam.newton.NewtonStep` damps them and
    corrects the step exactly. At most ``_MAX_DAMPED`` (one extra solve each), else none."""
    B, _, _, P, _, _, _ = _keys()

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
    return out if sum(len(d) for _, d in out) <= _MAX_DAMPED else []


def _describe(key: int, dims: list[int]) -> str:
    import gtsam

    sym = gtsam.Symbol(key)
    what = {"p": "tag", "b": "body"}.get(chr(sym.chr()), chr(sym.chr()))
    parts = [n for n, ds in (("rotation", {0, 1, 2}), ("position", {3, 4, 5})) if ds & set(dims)]
    return f"{what} {sym.index()} {' and '.join(parts)}"


def _solve_once(prob: RigProblem, st: RigState, use: list[NDArray[np.bool_]], opt: RigOptions, removed: list[str]):
    for _ in range(50):
        graph, values, meta = build_rig_graph(prob, st, use, opt)
        step = NewtonStep(graph, _loose_dims(prob, values))
        try:
            tol, gn = (
                (opt.relative_tol, opt.gn_iterations)
                if opt.huber_k is None
                else (opt.robust_relative_tol, opt.robust_gn_iterations)
            )
            result, iters = optimize(graph, values, opt.max_iterations, tol, gn, step)
            return graph, result, meta, iters, step
        except RuntimeError as exc:
            found = indeterminate(exc)
            if found is None:
                raise
            kind, idx = found
            (st.map_T_rig if kind == "frame" else st.map_T_tag).pop(idx, None)
            removed.append(f"{'stamp' if kind == 'frame' else 'tag'} {idx}")
    raise RuntimeError("too many indeterminate variables")  # pragma: no cover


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


def solve_rig(prob: RigProblem, init: RigState, options: RigOptions | None = None) -> RigResult:
    """Optimize the rig, tags, bodies and extrinsics; see the module docstring."""
    opt = options or RigOptions()
    st = RigState(dict(init.map_T_rig), dict(init.map_T_tag), dict(init.map_T_body), dict(init.rig_T_cam))
    use = [np.ones(len(o), dtype=bool) for o in prob.obs]
    removed: list[str] = []
    iters_total = 0
    if opt.huber_k is not None:
        # plain least squares first: from initial values still pixels off (cameras placed through
        # prior extrinsics), Huber down-weights whole cameras and leaves rarely seen tags
        # indeterminate; from the least-squares optimum it only has the outliers left to discount
        _, result, _, iters, _ = _solve_once(prob, st, use, replace(opt, huber_k=None), removed)
        iters_total += iters
        st = _read_state(result, st, prob)
    for rnd in range(2):
        graph, result, meta, iters, step = _solve_once(prob, st, use, opt, removed)
        iters_total += iters
        st = _read_state(result, st, prob)
        res = rig_residuals(prob, st)
        if opt.drop_rms_px is None or rnd == 1:
            break
        with np.errstate(invalid="ignore"):
            bad = [u & ~(np.sqrt(np.mean(r**2, axis=1)) <= opt.drop_rms_px) for u, r in zip(use, res)]
        if not any(np.any(b) for b in bad):
            break
        _check_rejection(use, bad, res, opt.drop_rms_px)
        use = [u & ~b for u, b in zip(use, bad)]
    out = RigResult(st, [u & np.all(np.isfinite(r), axis=1) for u, r in zip(use, res)], res)
    out.unconstrained, out.iterations, out.final_error = removed, iters_total, float(graph.error(result))
    out.factor_errors = _factor_errors(graph, result, meta)
    if step.active:
        out.damped = [_describe(k, d) for k, d in step.damped]
    if opt.covariances:
        from vispose.tagslam.rig_cov import rig_covariances

        rig_covariances(out, graph, result, prob, step)
    return out


def _factor_errors(graph: Any, result: Any, meta: list[tuple[str, int, int, int]]) -> list[tuple[str, int, int, float]]:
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
    counts: dict[int, int] = {}
    for o in prob.obs:
        for t in o.tag:
            counts[int(t)] = counts.get(int(t), 0) + 1
    out = {k: pr.T for k, pr in prob.body_prior.items()}
    for t, (k, prior) in sorted(prob.tag_body.items(), key=lambda kv: -counts.get(kv[0], 0)):
        if k not in out and t in map_T_tag:
            out[k] = map_T_tag[t] @ invert_T(prior.T)
    return out


__all__ = ["FIXED_SIGMA", "RigOptions", "RigProblem", "RigResult", "RigState", "build_rig_graph", "solve_rig"]
