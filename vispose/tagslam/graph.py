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
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.robust import huber_loss
from vispose.tagslam.ambiguity import inflate_ambiguous_frames
from vispose.tagslam.covariance import add_covariances
from vispose.tagslam.init import InitOptions
from vispose.tagslam.observations import Observations
from vispose.tagslam.rig_graph import RigOptions, RigProblem, RigState, solve_rig
from vispose.tagslam.rig_init import init_moving_bodies
from vispose.tagslam.tagslam_config import PosePrior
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


def folder_problem(
    obs: Observations,
    camera: CameraModel,
    known: Mapping[int, tuple[F64, F64, F64]],
    frames: list[int],
    motion_sigmas: tuple[float, float] | None = None,
    moving: Mapping[int, tuple[str, PosePrior | None]] | None = None,
) -> RigProblem:
    """The folder's problem: camera 0 = the rig, ``known`` tags ``{tag: (world_T_tag, position
    sigmas, rotation sigmas)}`` as priors, with ``motion_sigmas`` (m, rad per frame) identity
    links between consecutive ``frames`` (the posed ones, sorted), and the tags of ``moving``
    bodies ``{tag: (body, body_T_tag prior or None)}``."""
    odometry = []
    if motion_sigmas is not None:
        sig = np.array([motion_sigmas[1]] * 3 + [motion_sigmas[0]] * 3)
        odometry = [(a, b, np.eye(4), sig * np.sqrt(b - a)) for a, b in itertools.pairwise(frames)]
    names = sorted({body for body, _ in (moving or {}).values()})
    moving_tag = {int(t): (names.index(body), pr) for t, (body, pr) in (moving or {}).items()}
    return RigProblem(
        [obs],
        [camera],
        {0: np.eye(4)},
        {},
        {},
        {},
        tag_prior={
            int(t): PosePrior(np.asarray(T), np.asarray(pn), np.asarray(rn)) for t, (T, pn, rn) in known.items()
        },
        odometry=odometry,
        moving=names,
        moving_tag=moving_tag,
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
) -> GraphResult:
    """Optimize camera and tag poses (and those of ``moving`` bodies); see the module docstring."""
    opt = options or GraphOptions()
    cams = {int(f): np.asarray(T) for f, T in init_cams.items()}
    tags = {int(t): np.asarray(T) for t, T in init_tags.items()}
    seen = {int(f) for f, t in zip(obs.frame, obs.tag) if int(t) in tags}
    prob = folder_problem(obs, camera, known, sorted(seen & set(cams)), opt.motion_sigmas, moving)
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
    res = solve_rig(prob, RigState(cams, tags, {}, {0: np.eye(4)}, body_T_tag, map_T_moving), ropt)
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
    )
    if opt.covariances and (out.world_T_cam or out.world_T_tag):
        # the frame covariances and the variance factor from the static map's observations (those
        # of moving bodies' tags left out: a frame's covariance is then, if anything, wider)
        on_moving = np.isin(obs.tag, np.fromiter(prob.moving_tag, dtype=np.int64))
        moving_used = out.used & on_moving
        out.used = out.used & ~on_moving
        add_covariances(out, res.graph, res.optimum, obs, opt)
        inflate_ambiguous_frames(out, obs, camera, opt.pixel_noise)  # a pose's other IPPE minima
        out.used = out.used | moving_used
    return out


__all__ = ["GraphOptions", "GraphResult", "folder_problem", "solve_graph"]
