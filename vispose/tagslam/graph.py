"""The image folder's solve: one camera over a static map, through the one tag-SLAM solver
(:func:`vispose.tagslam.rig_graph.solve_rig`; graph and variables described there).

An image folder with ``tags.yaml`` is a one-camera rig whose camera is the rig (``rig_T_cam = I``,
a constant): :func:`folder_problem` builds that :class:`~vispose.tagslam.rig_graph.RigProblem`.
A stamp is the frame index (the image's position in the sorted folder,
:class:`vispose.sequence.ImageSequence`; the outputs name the image of each). The tags of known
pose (the anchor, a tag map) are priors on ``map_T_tag`` (the map is the world); the optional
smooth-motion prior is an identity odometry link between consecutive frames (sigmas growing with
the square root of the frame gap). The solver's robust loop runs with a Huber loss, rejection of
observations above ``drop_rms_px`` and, where one corner explains the error, of that corner only.

The frame covariances here are the exact marginals (:mod:`vispose.tagslam.covariance`: the map's
own uncertainty included), scaled by the a-posteriori variance factor, and widened where a
frame's pose has other IPPE minima (:mod:`vispose.tagslam.ambiguity`).

Tags on moving bodies (a TagSLAM-layout tags file's ``is_static: false`` bodies, ``moving``: tag
-> (body, ``body_T_tag`` prior)) make those bodies moving bodies of the problem, posed per frame
they are seen (:mod:`vispose.tagslam.rig_graph`), initialised from the camera's pose
(:func:`vispose.tagslam.rig_init.init_moving_bodies`): ``GraphResult.world_T_body``.

A TagSLAM tags file (:class:`FolderConfig`) is solved as the bag front-end solves its problem:
:func:`vispose.tagslam.amnesia.solve_tagslam` (``amnesia``, every moving body's fake odometry,
``max_subgraph_error`` with ``subgraph_abs_prior_*``), with the file's surveyed measurements.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.robust import huber_loss
from vispose.tagslam.ambiguity import (
    Alternatives,
    PoseView,
    inflate_ambiguous_frames,
    inflated_covariance,
    view_alternatives,
)
from vispose.tagslam.amnesia import MotionPrior, motion_of, solve_tagslam
from vispose.tagslam.covariance import add_covariances, adjoint_covariance, is_pose
from vispose.tagslam.fake_odom import UNSET_NOISE
from vispose.tagslam.frame_filters import FrameDrops, drop_lines, not_at_stamps
from vispose.tagslam.init import InitOptions
from vispose.tagslam.observations import Observations
from vispose.tagslam.problem import RigResult, graph_symbols, moving_keys
from vispose.tagslam.rig_graph import RigOptions, RigProblem, RigState, initial_bodies, solve_rig
from vispose.tagslam.rig_init import init_moving_bodies
from vispose.tagslam.tagslam_config import PosePrior, TagslamConfig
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
    world_T_body: dict[str, dict[int, F64]] = field(default_factory=dict)  # moving body -> frame -> pose
    body_T_tag: dict[int, F64] = field(default_factory=dict)  # tags on moving bodies, in their body's frame
    body_cov: dict[str, dict[int, F64]] = field(default_factory=dict)  # 6x6 of world_T_body, body frame
    # 6x6 of cam_T_body (the body seen from the frame's camera: what a label on it rests on), body frame
    cam_body_cov: dict[str, dict[int, F64]] = field(default_factory=dict)
    thrown: list[int] = field(default_factory=list)  # frames thrown away above max_subgraph_error
    notes: list[str] = field(default_factory=list)  # the summary's lines on how it was solved (amnesia ...)


@dataclass(frozen=True)
class FolderConfig:
    """A TagSLAM tags file's settings for the folder's solve: the config, the observations
    ``withheld`` from initialisation by its filters (per row; neither judged by
    ``max_subgraph_error`` nor in a frame's subgraph, as on the bag path) and the number of frames
    (the fake odometry links every consecutive pair; default: up to the last frame observed)."""

    config: TagslamConfig
    withheld: NDArray[np.bool_] | None = None
    n_frames: int | None = None


def folder_problem(
    obs: Observations,
    camera: CameraModel,
    known: Mapping[int, tuple[F64, F64, F64]],
    frames: list[int],
    motion_sigmas: tuple[float, float] | None = None,
    moving: Mapping[int, tuple[str, PosePrior | None]] | None = None,
    bodies: Mapping[int, tuple[str, PosePrior]] | None = None,
    measurements: Sequence[Any] = (),
) -> RigProblem:
    """The folder's problem: camera 0 = the rig, ``known`` tags ``{tag: (world_T_tag, position
    sigmas, rotation sigmas)}`` as priors, with ``motion_sigmas`` (m, rad per frame) identity
    links between consecutive ``frames`` (the posed ones, sorted), the tags of ``moving``
    bodies ``{tag: (body, body_T_tag prior or None)}`` and the tags placed on static ``bodies``
    without a pose ``{tag: (body, body_T_tag prior)}`` (the body's pose estimated, as on the bag
    path: ``RigProblem.tag_body``) and a TagSLAM file's surveyed ``measurements`` (distances,
    coordinates, planes between tags: ``RigProblem.measurements``, as the bag path passes them)."""
    odometry = []
    if motion_sigmas is not None:
        sig = np.array([motion_sigmas[1]] * 3 + [motion_sigmas[0]] * 3)
        odometry = [(a, b, np.eye(4), sig * np.sqrt(b - a)) for a, b in itertools.pairwise(frames)]
    names = sorted({body for body, _ in (moving or {}).values()})
    moving_tag = {int(t): (names.index(body), pr) for t, (body, pr) in (moving or {}).items()}
    statics = sorted({body for body, _ in (bodies or {}).values()})
    return RigProblem(
        [obs],
        [camera],
        {0: np.eye(4)},
        {},
        {int(t): (statics.index(body), pr) for t, (body, pr) in (bodies or {}).items()},
        {},
        tag_prior={
            int(t): PosePrior(np.asarray(T), np.asarray(pn), np.asarray(rn)) for t, (T, pn, rn) in known.items()
        },
        odometry=odometry,
        moving=names,
        moving_tag=moving_tag,
        measurements=list(measurements),
    )


def _frame_words(entry: str) -> str:
    """A solver removal entry in the folder's words: a stamp is a frame."""
    return "frame" + entry[len("stamp") :] if entry.startswith("stamp ") else entry


def solve_graph(
    obs: Observations,
    camera: CameraModel,
    init_cams: Mapping[int, F64],
    init_tags: Mapping[int, F64],
    known: Mapping[int, tuple[F64, F64, F64]],
    options: GraphOptions | None = None,
    moving: Mapping[int, tuple[str, PosePrior | None]] | None = None,
    bodies: Mapping[int, tuple[str, PosePrior]] | None = None,
    tagslam: FolderConfig | None = None,
) -> GraphResult:
    """Optimize camera and tag poses (and those of ``moving`` bodies, and of static ``bodies``
    without a pose); see the module docstring and :func:`folder_problem`; with a TagSLAM tags
    file (``tagslam``) solved as the bag path solves (:func:`_solve_config`)."""
    opt = options or GraphOptions()
    cams = {int(f): np.asarray(T) for f, T in init_cams.items()}
    tags = {int(t): np.asarray(T) for t, T in init_tags.items()}
    seen = {int(f) for f, t in zip(obs.frame, obs.tag) if int(t) in tags}
    measured = tagslam.config.measurements if tagslam is not None else ()
    prob = folder_problem(obs, camera, known, sorted(seen & set(cams)), opt.motion_sigmas, moving, bodies, measured)
    body_T_tag, map_T_moving = init_moving_bodies(prob, cams, {0: np.eye(4)}, InitOptions())
    gn = opt.gn_iterations
    ropt = RigOptions(
        pixel_noise=opt.pixel_noise,
        huber_k=opt.huber_k,
        drop_rms_px=opt.drop_rms_px,
        drop_single_corners=opt.drop_single_corners,
        corner_sigma_m=opt.corner_sigma_m,
        max_iterations=opt.max_iterations,
        gn_iterations=gn,
        robust_gn_iterations=gn if gn == 0 else RigOptions.robust_gn_iterations,
        covariances=False,
    )
    map_T_body = initial_bodies(prob, tags)  # static bodies without a pose: from their tags
    state = RigState(cams, tags, map_T_body, {0: np.eye(4)}, body_T_tag, map_T_moving)
    thrown: list[int] = []
    notes: list[str] = []
    if tagslam is None:
        res = solve_rig(prob, state, ropt)
    else:
        res, thrown, notes = _solve_config(prob, state, ropt, tagslam)
    st, residuals, corner_use = res.state, res.residuals_px[0], res.corner_used[0]
    obs_error = np.nansum(np.where(corner_use, huber_loss(residuals / opt.pixel_noise, opt.huber_k), 0.0), axis=1)
    out = GraphResult(
        dict(st.map_T_rig),
        dict(st.map_T_tag),
        residuals,
        res.used[0],
        corner_used=corner_use,
        obs_error=obs_error,
        prior_error=dict(res.tag_prior_error),
        unconstrained=[_frame_words(u) for u in res.unconstrained],
        iterations=res.iterations,
        initial_error=res.initial_error,
        final_error=res.final_error,
        world_T_body={name: st.moving_poses(k) for k, name in enumerate(prob.moving)},
        body_T_tag=dict(st.body_T_tag),
        thrown=thrown,
        notes=notes,
    )
    if opt.covariances and res.graph is None:  # amnesia: each frame's own solve's covariances
        _stamp_covariances(out, res, prob)
    elif opt.covariances and (out.world_T_cam or out.world_T_tag):
        # the frame covariances and the variance factor from the static map's observations (those
        # of moving bodies' tags left out: a frame's covariance is then, if anything, wider)
        on_moving = np.isin(obs.tag, np.fromiter(prob.moving_tag, dtype=np.int64))
        moving_used = out.used & on_moving
        out.used = out.used & ~on_moving
        add_covariances(out, res.graph, res.optimum, obs, opt)
        # a pose's other IPPE minima, scored by the motion prior's links too
        inflate_ambiguous_frames(out, obs, camera, opt.pixel_noise, res.graph, res.optimum)
        out.used = out.used | moving_used
        cam_body_covariances(out, prob, res.graph, res.optimum)
        inflate_ambiguous_bodies(out, prob, obs, camera, opt.pixel_noise)
    return out


def _camera_motion(cfg: TagslamConfig, prob: RigProblem) -> MotionPrior | None:
    """The camera's fake odometry, as the bag path gives its rig's
    (:func:`~vispose.tagslam.amnesia.motion_of`): the camera's body is the config's one moving
    body without tags (the folder has no cameras.yaml naming a ``rig_body``); where there is no
    such body, TagSLAM's rule for a body that gives no noise (1 m / 1 rad where another moving
    body has one, else none)."""
    carriers = set(prob.moving)
    tagless = [b.name for b in cfg.bodies if not b.is_static and b.name not in carriers]
    if len(tagless) == 1:
        return motion_of(cfg, tagless[0])
    return MotionPrior(UNSET_NOISE) if any(b.fake_odom is not None for b in cfg.bodies if not b.is_static) else None


def _solve_config(
    prob: RigProblem, state: RigState, ropt: RigOptions, tagslam: FolderConfig
) -> tuple[RigResult, list[int], list[str]]:
    """The bag path's solve of ``prob`` (:func:`~vispose.tagslam.amnesia.solve_tagslam`: amnesia,
    fake odometry, ``max_subgraph_error``); the result per row of ``prob``'s observations (those
    of the frames thrown away unused), the frames thrown away and the summary's lines. The
    smooth-motion prior (``prob.odometry``) stands for the camera's fake odometry where given."""
    cfg = tagslam.config
    obs = prob.obs[0]
    n = tagslam.n_frames if tagslam.n_frames is not None else int(np.max(obs.frame, initial=-1)) + 1
    motion = None if prob.odometry else _camera_motion(cfg, prob)
    opt = replace(ropt, covariances=True) if cfg.amnesia else ropt
    drops = FrameDrops()
    withheld = None if tagslam.withheld is None else [np.asarray(tagslam.withheld, dtype=bool)]
    res, _, lines = solve_tagslam(cfg, prob, state, opt, motion, False, n, ["camera"], drops, withheld)
    keep = not_at_stamps(prob, drops.stamps)[0]
    if not keep.all():
        used, resid = np.zeros(len(obs), dtype=bool), np.full((len(obs), 4), np.nan)
        corners = np.zeros((len(obs), 4), dtype=bool)
        used[keep], resid[keep], corners[keep] = res.used[0], res.residuals_px[0], res.corner_used[0]
        res = replace(res, used=[used], residuals_px=[resid], corner_used=[corners])
    return res, list(drops.stamps), [_frame_words(w) for w in lines + drop_lines(cfg, drops)]


def _stamp_covariances(out: GraphResult, res: RigResult, prob: RigProblem) -> None:
    """Amnesia's covariances (no one graph holds every frame): each frame's, tag's and moving body's
    from the solve that posed it (the camera is the rig: ``map_T_rig``'s covariance is the frame's)."""
    out.cam_cov = {s: c for s, c in res.rig_cov.items() if s in out.world_T_cam}
    out.tag_cov = {t: c for t, c in res.tag_cov.items() if t in out.world_T_tag}
    for (k, s), c in res.moving_cov.items():
        out.body_cov.setdefault(prob.moving[k], {})[s] = c
    for (k, s), c in res.moving_rig_cov.items():
        out.cam_body_cov.setdefault(prob.moving[k], {})[s] = c


def cam_body_covariances(out: GraphResult, prob: RigProblem, graph: Any, optimum: Any) -> None:
    """``out.cam_body_cov``: per moving body and frame the covariance of ``cam_T_body`` (body
    frame, rotation first, scaled by the variance factor), the exact marginal of the solver's
    ``body_T_rig`` key ``r`` carried to its inverse. In the folder's graph nothing but the tie
    ``x = d r`` links a body's ``d`` (no odometry of moving bodies), so marginalising ``d`` removes
    the tie and ``r``'s marginal is that of the subgraph of the bodies' own factors: their tags'
    corners, priors and projections (one small factorization, not the whole map's)."""
    import gtsam

    _, _, L, P, W, _, _ = graph_symbols()
    tags = [t for t in prob.moving_tag if t in out.body_T_tag]
    keys = {int(k) for t in tags for k in [P(t)] + [c(4 * t + i) for c in (W, L) for i in range(4)]}
    rkeys = {(k, f): moving_keys(k, f)[1] for k, name in enumerate(prob.moving) for f in out.world_T_body[name]}
    keys |= set(rkeys.values())
    sub, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for j in range(graph.size()):
        f = graph.at(j)
        if f is not None and set(f.keys()) <= keys:
            sub.add(f)
    for k in sorted(keys):
        if optimum.exists(k):
            values.insert(k, optimum.atPose3(k) if is_pose(k) else optimum.atPoint3(k))
    try:
        marg = gtsam.Marginals(sub, values)
    except RuntimeError:  # indeterminate: the covariance pass has named what (out.unconstrained)
        return
    for (k, f), rk in sorted(rkeys.items()):
        if values.exists(rk):
            cov = adjoint_covariance(values.atPose3(rk), np.asarray(marg.marginalCovariance(rk)))
            out.cam_body_cov.setdefault(prob.moving[k], {})[f] = out.variance_factor * cov


def inflate_ambiguous_bodies(
    out: GraphResult, prob: RigProblem, obs: Observations, camera: CameraModel, pixel_noise: float
) -> int:
    """Widen ``out.cam_body_cov`` where a body's pose seen from the camera has other minima (a
    body seen through one sticker: the IPPE branches, :mod:`vispose.tagslam.ambiguity`), as the
    frames' covariances are widened: the body frame taken as the world, the camera's pose in it
    (``body_T_cam``) is the pose with its tags ``body_T_tag`` held; ``out.body_cov`` (the map
    pose, body frame) by the same minima placed through the frame's camera pose (the same
    body-frame offsets); returns how many were widened."""
    sigma = pixel_noise * float(np.sqrt(max(out.variance_factor, 1.0)))
    corner_w = np.ones((len(obs), 4)) if out.corner_used is None else np.asarray(out.corner_used, dtype=np.float64)
    rows: dict[tuple[str, int], list[tuple[int, F64]]] = {}
    for i in np.flatnonzero(np.asarray(out.used, dtype=bool)):
        t, f = int(obs.tag[i]), int(obs.frame[i])
        if t in prob.moving_tag and t in out.body_T_tag:
            name = prob.moving[prob.moving_tag[t][0]]
            if f in out.cam_body_cov.get(name, {}) and f in out.world_T_cam:
                rows.setdefault((name, f), []).append((int(i), out.body_T_tag[t]))
    cam_T_body = {(n, f): invert_T(out.world_T_cam[f]) @ out.world_T_body[n][f] for n, f in rows}
    views = [PoseView(invert_T(cam_T_body[key]), np.eye(4)[None], [r]) for key, r in rows.items()]
    widened = 0
    for (name, f), alt in zip(rows, view_alternatives(views, [camera], [obs], [corner_w])):
        if len(alt.sq):
            other = Alternatives(invert_T(alt.world_T_rig), alt.sq, alt.sq_solved)  # cam_T_body
            cov = out.cam_body_cov[name][f]
            out.cam_body_cov[name][f] = inflated_covariance(cov, cam_T_body[(name, f)], other, sigma)
            world = out.body_cov.get(name, {})
            if f in world:  # the same minima in the map (the camera held): the same body-frame offsets
                in_map = Alternatives(out.world_T_cam[f] @ other.world_T_rig, alt.sq, alt.sq_solved)
                world[f] = inflated_covariance(world[f], out.world_T_body[name][f], in_map, sigma)
            widened += 1
    return widened


__all__ = [
    "GraphOptions",
    "FolderConfig",
    "GraphResult",
    "cam_body_covariances",
    "folder_problem",
    "inflate_ambiguous_bodies",
    "solve_graph",
]
