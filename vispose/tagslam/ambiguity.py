"""What a pose's covariance leaves out where it rests on one planar square: the other pose.

A square tag seen by one camera has two planar-pose solutions (IPPE) that may explain its corners
almost equally well (:mod:`vispose.tagslam.init`). The solver settles in one of them, and the
marginal covariance it reports is the curvature of that one minimum: a frame that sees a single
tag nearly head-on can sit 0.1-1 m from the truth with a sigma of a few centimetres (the other
minimum is the truth). On a synthetic sequence of such frames 75-85 % of the single-tag frames
had their true error within 2 sigma, against 100 % of the frames with several tags.

So, per posed frame, the other minima are looked for and their probability added as a mixture:

1. every IPPE branch of every tag the frame keeps, placed through that tag's solved pose, is a
   candidate camera pose; those whose corners fit within ``cap_px`` (RMS over the frame's kept
   corners) are refined on all the frame's corners with the tags held (Gauss-Newton, Huber), and
   those that end up away from the solved pose (``min_rotation_deg``) and from each other are the
   frame's alternatives (a frame with several tags has none: a flipped branch of one tag does not
   fit the others);
2. each alternative ``i`` gets the probability of its own fit against the solved pose's under the
   Gaussian pixel noise and every other factor that holds the pose,
   ``w_i = exp(-l_i) / (1 + sum_j exp(-l_j))``, ``l_i = (S_i - S_0) / 2 s^2 + (Q_i - Q_0) / 2``
   (``S`` the sum of squared corner residuals, ``s`` the pixel noise times the a-posteriori
   variance factor's square root, at least the pixel noise; ``Q`` the chi^2 of the factors that
   tie the pose to other poses of its own body or hold it alone, :func:`link_chi2`: odometry,
   fake odometry, a static rig's ties to its neighbouring stamps at their solved poses, amnesia's
   carried prior; an alternative 10-30 degrees away that 12.5 mm / 12.5 mrad links rule out gets
   ~0 weight);
3. the frame's covariance becomes that of the mixture about the solved pose,
   ``C + sum_i w_i d_i d_i^T``, ``d_i`` the alternative's offset in the covariance's own
   coordinates (rotation vector, then the position offset, both in the solved camera frame).

The tag's own uncertainty is already in ``C``: the covariances are the marginals, the tags' joint
covariance included (:mod:`vispose.tagslam.covariance`).

One implementation for every pose the solver reports (:func:`rig_alternatives`): a rig of C
cameras held at their ``rig_T_cam``, the tags held. The image folder's frame is a rig of one camera
(:func:`inflate_ambiguous_frames`); on the bag path (:func:`inflate_ambiguous_stamps`) the rig's
pose per stamp (``RigResult.rig_cov``: the static tags its cameras see), and a moving body's pose
at a stamp (``moving_cov``), which is the same problem turned around: the body's ``body_T_map`` is
the pose, the rig's cameras at that stamp (``map_T_rig rig_T_cam``) its cameras, its tags at
``body_T_tag``. There ``s`` is the pixel noise times the square root of the variance factor of the
used corners (at least the pixel noise), though the covariances themselves are not scaled by it.
On synthetic bag sequences (tests/vispose/tagslam/test_bag_ambiguity.py) the single-tag stamps
had their true position error within 2 sigma on 36-100 % (83-100 % widened), and a moving body seen
through one 6 cm tag its orientation error on 51 % (100 % widened).

Where links hold the pose they decide: on TagSLAM's test_11 (VIO odometry, 12.5 mm / 12.5 mrad
links) the corners alone widened 798 stamps, 691 of 4,500 to over 2x TagSLAM's published sigma
(median 14.5x); with the links none is widened (sigma / exact marginal at most 1.000, test_21
too). Synthetic: single-tag stamps with odometry, a moving body with fake odometry, the folder's
frames with the smooth-motion prior keep their exact marginal (median ratio 1.000, at most
1.002-1.09; corners alone medians 1.1-6.4), within 2 sigma on 97-100 %. The neighbours are held at
their solved poses: a run of stamps that all rest on one tag each and could flip together is
scored as if only the one stamp flipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.tagslam.geometry import refine_rig_poses
from vispose.tagslam.observations import Observations
from vispose.tagslam.problem import RigProblem, RigResult, graph_symbols, moving_keys
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T, make_T, matrix_to_rotvec, rotation_angle
from vispose.typing import F64

#: candidates whose RMS on the frame's kept corners exceeds this (px) are not refined
CAP_PX = 10.0
#: an alternative closer than this (degrees) to the solved pose, or to another one, is the same minimum
MIN_ROTATION_DEG = 2.0


@dataclass(frozen=True)
class Alternatives:
    """The other local minima of one pose: ``world_T_rig`` ``(A, 4, 4)`` (the camera's pose where
    the rig is one camera) and the sums of squared corner residuals (px^2) of each ``(A,)`` and of
    the solved pose (``sq_solved``), and what the pose's other factors add (``link``)."""

    world_T_rig: F64
    sq: F64
    sq_solved: float
    link: F64 | None = None  # (A,) chi^2 of the pose's links over the solved pose's (link_chi2); None: none


def batch_alternatives(
    camera: CameraModel,
    world_T_cam: F64,
    world_T_tag: F64,
    cam_T_tag_ippe: F64,
    ippe_ok: NDArray[np.bool_],
    size: F64,
    corners_uv: F64,
    corner_weight: F64,
    *,
    cap_px: float = CAP_PX,
    min_rotation_deg: float = MIN_ROTATION_DEG,
) -> list[Alternatives]:
    """The alternative camera poses of F frames of one camera, each seeing up to K tags (padded
    to K): :func:`rig_alternatives` of a rig of that one camera (``rig_T_cam = I``).

    ``world_T_cam`` (F, 4, 4) the solved poses; per frame and tag: ``world_T_tag`` (F, K, 4, 4)
    the solved map, ``cam_T_tag_ippe`` (F, K, 2, 4, 4) its two IPPE solutions and ``ippe_ok``
    (F, K, 2) which exist, ``size`` (F, K), ``corners_uv`` (F, K, 4, 2), ``corner_weight``
    (F, K, 4) 1 for a kept corner, 0 not (0 on padding, whose ``ippe_ok`` is False). One frame:
    give each array with a leading axis of 1 and take ``[0]``."""
    eye = np.broadcast_to(np.eye(4), (len(world_T_cam), 1, 4, 4))
    return rig_alternatives(
        [camera],
        world_T_cam,
        eye,
        np.asarray(world_T_tag)[:, None],
        np.asarray(cam_T_tag_ippe)[:, None],
        np.asarray(ippe_ok)[:, None],
        np.asarray(size)[:, None],
        np.asarray(corners_uv)[:, None],
        np.asarray(corner_weight)[:, None],
        cap_px=cap_px,
        min_rotation_deg=min_rotation_deg,
    )


def rig_alternatives(
    cameras: Sequence[CameraModel],
    world_T_rig: F64,
    rig_T_cam: F64,
    world_T_tag: F64,
    cam_T_tag_ippe: F64,
    ippe_ok: NDArray[np.bool_],
    size: F64,
    corners_uv: F64,
    corner_weight: F64,
    *,
    cap_px: float = CAP_PX,
    min_rotation_deg: float = MIN_ROTATION_DEG,
) -> list[Alternatives]:
    """The alternative poses of F rigs of C cameras (held at ``rig_T_cam`` (F, C, 4, 4)), each
    camera seeing up to K tags (padded to K): ``world_T_rig`` (F, 4, 4) the solved poses; per
    pose, camera and tag ``world_T_tag`` (F, C, K, 4, 4), ``cam_T_tag_ippe`` (F, C, K, 2, 4, 4),
    ``ippe_ok`` (F, C, K, 2), ``size`` (F, C, K), ``corners_uv`` (F, C, K, 4, 2) and
    ``corner_weight`` (F, C, K, 4), as in :func:`batch_alternatives`."""
    F, C, K = np.shape(size)
    cam_T_rig = invert_T(np.asarray(rig_T_cam, dtype=np.float64))
    cands = (world_T_tag[:, :, :, None] @ invert_T(cam_T_tag_ippe) @ cam_T_rig[:, :, None, None]).reshape(F, -1, 4, 4)
    corners = tag_corners_tag(1.0) * np.asarray(size, dtype=np.float64)[..., None, None]  # (F, C, K, 4, 3)
    pts = np.einsum("fckij,fckmj->fckmi", world_T_tag[..., :3, :3], corners) + world_T_tag[..., None, :3, 3]
    pts, uv = pts.reshape(F, C, 4 * K, 3), np.asarray(corners_uv).reshape(F, C, 4 * K, 2)
    w = np.asarray(corner_weight, dtype=np.float64).reshape(F, C, 4 * K)
    sq_solved = _sq(cameras, world_T_rig, rig_T_cam, pts, uv, w)
    n_w = np.maximum(w.sum(axis=(1, 2)), 1.0)
    far = np.degrees(rotation_angle(cands[..., :3, :3], world_T_rig[:, None, :3, :3])) > min_rotation_deg
    fr, cj = np.nonzero(np.reshape(ippe_ok, (F, -1)) & far & (w.sum(axis=(1, 2)) > 0)[:, None])
    # first on one corner of each tag: a lower bound of the sum, so this drops no candidate that fits
    one = np.s_[:, :, ::4]
    bound = _sq(cameras, cands[fr, cj], rig_T_cam[fr], pts[one][fr], uv[one][fr], w[one][fr])
    fr, cj = fr[bound <= cap_px**2 * n_w[fr]], cj[bound <= cap_px**2 * n_w[fr]]
    fits = np.sqrt(_sq(cameras, cands[fr, cj], rig_T_cam[fr], pts[fr], uv[fr], w[fr]) / n_w[fr]) <= cap_px
    fr, cj = fr[fits], cj[fits]
    out = [Alternatives(np.zeros((0, 4, 4)), np.zeros(0), float(sq_solved[f])) for f in range(F)]
    if fr.size == 0:
        return out
    refined = refine_rig_poses(cameras, cands[fr, cj], rig_T_cam[fr], pts[fr], uv[fr], w[fr])
    sq = _sq(cameras, refined, rig_T_cam[fr], pts[fr], uv[fr], w[fr])
    for f in np.unique(fr):
        rows = np.flatnonzero(fr == f)
        keep: list[int] = []
        for i in rows[np.argsort(sq[rows], kind="stable")]:
            seen = [world_T_rig[f], *(refined[j] for j in keep)]
            if np.isfinite(sq[i]) and all(
                np.degrees(rotation_angle(refined[i, :3, :3], T[:3, :3])) > min_rotation_deg for T in seen
            ):
                keep.append(int(i))
        out[f] = Alternatives(refined[keep], sq[keep], float(sq_solved[f]))
    return out


#: points projected per call of :func:`_sq` (memory bound for many candidates of many-tag poses)
_CHUNK_POINTS = 200_000


def _sq(cameras: Sequence[CameraModel], world_T_rig: F64, rig_T_cam: F64, pts_world: F64, uv: F64, w: F64) -> F64:
    """Weighted sums of squared corner residuals (px^2) ``(n,)`` of rig poses ``(n, 4, 4)`` with
    cameras at ``rig_T_cam`` ``(n, C, 4, 4)`` on each pose's points ``(n, C, N, 3)``, pixels
    ``(n, C, N, 2)`` and weights ``(n, C, N)`` (inf where a kept corner leaves its camera's field
    of view)."""
    n, C, N = pts_world.shape[:3]
    step = max(1, _CHUNK_POINTS // max(C * N, 1))
    if n > step:
        return np.concatenate(
            [_sq(cameras, world_T_rig[a : a + step], rig_T_cam[a : a + step], pts_world[a : a + step],
                 uv[a : a + step], w[a : a + step]) for a in range(0, n, step)]
        )  # fmt: skip
    cam_T_world = invert_T(world_T_rig[:, None] @ rig_T_cam)  # (n, C, 4, 4)
    p = pts_world @ np.swapaxes(cam_T_world[..., :3, :3], -1, -2) + cam_T_world[..., None, :3, 3]
    proj = np.zeros(p.shape[:-1] + (2,))
    ok = np.zeros(p.shape[:-1], dtype=bool)
    for c, cam in enumerate(cameras):
        pc, okc = cam.project_valid(p[:, c].reshape(-1, 3))
        proj[:, c], ok[:, c] = pc.reshape(n, N, 2), okc.reshape(n, N)
    r2 = np.sum((proj - uv) ** 2, axis=-1).reshape(n, C * N)
    kept = w.reshape(n, C * N) > 0
    ok = ok.reshape(n, C * N) | ~kept
    return np.where(np.all(ok, axis=-1), np.sum(np.where(kept, r2 * w.reshape(n, C * N), 0.0), axis=-1), np.inf)


def mixture_weights(sq_solved: float, sq: F64, sigma_px: float, link: F64 | None = None) -> F64:
    """The probabilities ``(A,)`` of the alternatives (the solved pose takes the rest), from their
    fits against the solved pose's under Gaussian pixel noise ``sigma_px`` and, where given, the
    chi^2 ``link`` ``(A,)`` the pose's other factors add at each (:func:`link_chi2`)."""
    if len(sq) == 0:
        return np.zeros(0)
    logit = -(np.asarray(sq, dtype=np.float64) - sq_solved) / (2.0 * sigma_px**2)
    if link is not None:
        logit = logit - 0.5 * np.asarray(link, dtype=np.float64)
    top = max(0.0, float(np.max(logit)))
    e = np.exp(logit - top)
    return np.asarray(e / (np.exp(-top) + np.sum(e)))


def offsets(world_T_cam: F64, alternatives: F64) -> F64:
    """``(A, 6)`` offsets of ``alternatives`` from ``world_T_cam`` in the frame covariances'
    coordinates: rotation vector of ``R^T R_i``, then ``R^T (t_i - t)`` (camera frame)."""
    R = world_T_cam[:3, :3]
    rot = matrix_to_rotvec(R.T[None] @ alternatives[:, :3, :3])
    pos = (alternatives[:, :3, 3] - world_T_cam[:3, 3]) @ R
    return np.concatenate([rot, pos], axis=1)


def inflated_covariance(cov: F64, world_T_cam: F64, alt: Alternatives, sigma_px: float) -> F64:
    """``cov`` (6x6, rotation first, in the pose's own frame) widened to the mixture of the solved
    pose ``world_T_cam`` and its alternatives about it: ``cov + sum_i w_i d_i d_i^T``."""
    w = mixture_weights(alt.sq_solved, alt.sq, sigma_px, alt.link)
    if w.size == 0:
        return cov
    d = offsets(world_T_cam, alt.world_T_rig)
    return np.asarray(cov + (d * w[:, None]).T @ d)


def link_chi2(graph: Any, optimum: Any, keys: Sequence[int], poses: Sequence[F64]) -> list[F64]:
    """Per pose ``i``: how much worse (chi^2, twice GTSAM's error) the factors that tie the pose
    variable ``keys[i]`` to other poses of its own kind, or hold it alone, fit at each of
    ``poses[i]`` ``(A_i, 4, 4)`` (the value that key holds) than at ``optimum``, the other poses
    held at their solved values: the rig's ``x`` to its neighbouring stamps' (odometry, fake
    odometry, a static rig's ties) and amnesia's carried prior; a moving body's ``d`` likewise.
    Factors that join other kinds of variables (projections, the ``x = d r`` ties) are the
    corners' part of the score, :func:`rig_alternatives`. A key absent from ``graph``: zeros."""
    import gtsam

    from vispose.tagslam.factors import pose3

    index = gtsam.VariableIndex(graph)
    out: list[F64] = []
    for key, alt in zip(keys, poses):
        chi = np.zeros(len(alt))
        out.append(chi)
        if len(alt) == 0 or not optimum.exists(key):
            continue
        kind = gtsam.Symbol(key).chr()
        for j in index.at(key):
            f = graph.at(j)
            if f is None or any(gtsam.Symbol(k).chr() != kind for k in f.keys()):
                continue
            values = gtsam.Values()
            for k in f.keys():
                values.insert(k, optimum.atPose3(k))
            at_optimum = f.error(values)
            for a, T in enumerate(alt):
                values.update(key, pose3(T))
                chi[a] += 2.0 * (f.error(values) - at_optimum)
    return out


def with_links(
    alts: Sequence[Alternatives], graph: Any, optimum: Any, keys: Sequence[int], poses: Sequence[F64]
) -> list[Alternatives]:
    """``alts`` with their :func:`link_chi2` (``poses[i]``: the alternatives as the values of
    ``keys[i]``); unchanged without a graph."""
    if graph is None or optimum is None:
        return list(alts)
    chi = link_chi2(graph, optimum, keys, poses)
    return [Alternatives(a.world_T_rig, a.sq, a.sq_solved, c) for a, c in zip(alts, chi)]


@dataclass(frozen=True)
class PoseView:
    """One solved pose and what it rests on: ``world_T_rig``, its C cameras at ``rig_T_cam``
    ``(C, 4, 4)`` (held) and, per camera, the observations ``(index into that camera's
    Observations, world_T_tag)`` (tags held)."""

    world_T_rig: F64
    rig_T_cam: F64
    rows: list[list[tuple[int, F64]]]


#: padding of :func:`view_alternatives`: a tag 1 m ahead of its camera, facing it (weight 0)
_AHEAD = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1.0])


def view_alternatives(
    views: Sequence[PoseView], cameras: Sequence[CameraModel], obs: Sequence[Observations], corner_w: Sequence[F64]
) -> list[Alternatives]:
    """:func:`rig_alternatives` of ``views`` (padded to the most tags one camera of one view
    sees); ``obs`` and ``corner_w`` (M_c, 4) per camera."""
    F, C = len(views), len(cameras)
    K = max((len(r) for v in views for r in v.rows), default=0)
    if F == 0 or K == 0:
        return [Alternatives(np.zeros((0, 4, 4)), np.zeros(0), 0.0) for _ in views]
    W, ippe = np.zeros((F, C, K, 4, 4)), np.tile(np.eye(4), (F, C, K, 2, 1, 1))
    ok, size = np.zeros((F, C, K, 2), dtype=bool), np.full((F, C, K), 0.1)
    uv, w = np.zeros((F, C, K, 4, 2)), np.zeros((F, C, K, 4))
    for f, v in enumerate(views):
        W[f] = (v.world_T_rig @ v.rig_T_cam @ _AHEAD)[:, None]
        for c, rows in enumerate(v.rows):
            if not rows:
                continue
            i = np.array([r[0] for r in rows])
            n = len(i)
            W[f, c, :n] = np.stack([r[1] for r in rows])
            ippe[f, c, :n], ok[f, c, :n] = obs[c].ippe[i], np.isfinite(obs[c].ippe_rms[i])
            size[f, c, :n], uv[f, c, :n], w[f, c, :n] = obs[c].size[i], obs[c].corners_uv[i], corner_w[c][i]
    world_T_rig = np.stack([v.world_T_rig for v in views])
    return rig_alternatives(cameras, world_T_rig, np.stack([v.rig_T_cam for v in views]), W, ippe, ok, size, uv, w)


def inflate_ambiguous_frames(
    out: Any, obs: Observations, camera: CameraModel, pixel_noise: float, graph: Any = None, optimum: Any = None
) -> int:
    """Widen ``out.cam_cov`` (a solved :class:`~vispose.tagslam.graph.GraphResult`) where a frame's
    pose has other minima (see the module docstring), each alternative scored also by the frame's
    links in ``graph`` at ``optimum`` (the smooth-motion prior, :func:`link_chi2`; None: by its
    corners alone); returns how many frames were widened."""
    sigma = pixel_noise * float(np.sqrt(max(out.variance_factor, 1.0)))
    corner_w = np.ones((len(obs), 4)) if out.corner_used is None else np.asarray(out.corner_used, dtype=np.float64)
    by_frame: dict[int, list[tuple[int, F64]]] = {}
    for i in np.flatnonzero(np.asarray(out.used, dtype=bool)):
        by_frame.setdefault(int(obs.frame[i]), []).append((int(i), out.world_T_tag[int(obs.tag[i])]))
    frames = [f for f in out.cam_cov if by_frame.get(int(f)) and f in out.world_T_cam]
    views = [PoseView(out.world_T_cam[f], np.eye(4)[None], [by_frame[int(f)]]) for f in frames]
    alts = view_alternatives(views, [camera], [obs], [corner_w])
    X = graph_symbols()[5]
    alts = with_links(alts, graph, optimum, [int(X(f)) for f in frames], [a.world_T_rig for a in alts])
    widened = 0
    for f, alt in zip(frames, alts):
        if len(alt.sq):
            out.cam_cov[f] = inflated_covariance(out.cam_cov[f], out.world_T_cam[f], alt, sigma)
            widened += _widens(alt, sigma)
    return widened


def _variance_factor(out: RigResult, prob: RigProblem) -> float:
    """The a-posteriori variance factor of a solved rig (``sum (e / pixel_noise)^2 / dof`` over the
    used corners, at the pixel noise 1; the caller divides by its square)."""
    st = out.state
    kept = [cu & u[:, None] for cu, u in zip(out.corner_used, out.used)] if out.corner_used else []
    sq = sum(float(np.sum(r[k] ** 2)) for r, k in zip(out.residuals_px, kept))
    n_var = len(st.map_T_rig) + len(st.map_T_tag) + len(st.body_T_tag) + len(st.map_T_moving) + len(prob.free)
    dof = 2 * sum(int(k.sum()) for k in kept) - 6 * n_var
    return sq / dof if dof > 0 else 1.0


def inflate_ambiguous_stamps(
    out: RigResult, prob: RigProblem, pixel_noise: float, graph: Any = None, optimum: Any = None
) -> tuple[int, int]:
    """Widen ``out.rig_cov`` (the rig's pose per stamp, its cameras held at their solved
    ``rig_T_cam``, the static tags held) and ``out.moving_cov`` (a moving body's pose at a stamp,
    seen through its tags by the held rig; and ``out.moving_rig_cov``, the same pose seen from
    the rig, by the same minima) where the pose has other minima (see the module
    docstring), each alternative scored also by the pose's links in ``graph`` at ``optimum``
    (:func:`link_chi2`; None: by its corners alone); returns how many rig stamps and moving-body
    poses were widened (an alternative holding a weight of at least :data:`MIN_WEIGHT`)."""
    st = out.state
    sigma = pixel_noise * float(np.sqrt(max(_variance_factor(out, prob) / pixel_noise**2, 1.0)))
    C = len(prob.cameras)
    rig_T_cam = np.stack([st.rig_T_cam.get(c, np.eye(4)) for c in range(C)])
    rig: dict[int, list[list[tuple[int, F64]]]] = {}
    moving: dict[tuple[int, int], list[list[tuple[int, F64]]]] = {}
    for c, (o, used) in enumerate(zip(prob.obs, out.used)):
        if c not in st.rig_T_cam:
            continue
        for i in np.flatnonzero(used):
            s, t = int(o.frame[i]), int(o.tag[i])
            k = prob.moving_of(t)
            if k is None and s in out.rig_cov and s in st.map_T_rig and t in st.map_T_tag:
                rig.setdefault(s, [[] for _ in range(C)])[c].append((int(i), st.map_T_tag[t]))
            elif k is not None and (k, s) in out.moving_cov and (k, s) in st.map_T_moving and t in st.body_T_tag:
                moving.setdefault((k, s), [[] for _ in range(C)])[c].append((int(i), st.body_T_tag[t]))
    # a moving body's pose as a rig's: body_T_map, its cameras at map_T_cam, its tags at body_T_tag
    views = [PoseView(st.map_T_rig[s], rig_T_cam, rows) for s, rows in rig.items()]
    views += [
        PoseView(invert_T(st.map_T_moving[ks]), st.map_T_rig[ks[1]] @ rig_T_cam, rows) for ks, rows in moving.items()
    ]
    corner_w = [
        np.asarray(out.corner_used[c] if out.corner_used else np.ones((len(o), 4)), dtype=np.float64)
        for c, o in enumerate(prob.obs)
    ]
    alts = view_alternatives(views, prob.cameras, prob.obs, corner_w)
    X = graph_symbols()[5]
    keys = [int(X(s)) for s in rig] + [moving_keys(*ks)[0] for ks in moving]  # map_T_rig, map_T_body
    values = [a.world_T_rig for a in alts[: len(rig)]] + [invert_T(a.world_T_rig) for a in alts[len(rig) :]]
    alts = with_links(alts, graph, optimum, keys, values)
    n_rig = n_moving = 0
    for s, alt in zip(rig, alts[: len(rig)]):
        if len(alt.sq):
            out.rig_cov[s] = inflated_covariance(out.rig_cov[s], st.map_T_rig[s], alt, sigma)
            n_rig += _widens(alt, sigma)
    for ks, alt in zip(moving, alts[len(rig) :]):
        if len(alt.sq):
            body = Alternatives(invert_T(alt.world_T_rig), alt.sq, alt.sq_solved, alt.link)  # map_T_body
            out.moving_cov[ks] = inflated_covariance(out.moving_cov[ks], st.map_T_moving[ks], body, sigma)
            if ks in out.moving_rig_cov:  # the same minima seen from the rig (held): rig_T_body
                rig_T_map = invert_T(st.map_T_rig[ks[1]])
                seen = Alternatives(rig_T_map @ body.world_T_rig, alt.sq, alt.sq_solved, alt.link)
                T = rig_T_map @ st.map_T_moving[ks]
                out.moving_rig_cov[ks] = inflated_covariance(out.moving_rig_cov[ks], T, seen, sigma)
            n_moving += _widens(alt, sigma)
    return n_rig, n_moving


#: an alternative below this weight does not count as widening its pose (it still adds its share)
MIN_WEIGHT = 1e-6


def _widens(alt: Alternatives, sigma_px: float) -> int:
    """1 where an alternative of ``alt`` holds at least :data:`MIN_WEIGHT`, else 0."""
    w = mixture_weights(alt.sq_solved, alt.sq, sigma_px, alt.link)
    return int(w.size > 0 and float(np.max(w)) >= MIN_WEIGHT)


__all__ = [
    "Alternatives",
    "PoseView",
    "batch_alternatives",
    "inflate_ambiguous_frames",
    "inflate_ambiguous_stamps",
    "inflated_covariance",
    "link_chi2",
    "mixture_weights",
    "offsets",
    "rig_alternatives",
    "view_alternatives",
    "with_links",
]
