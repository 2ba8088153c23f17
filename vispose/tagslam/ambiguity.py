"""What a frame's covariance leaves out where its pose rests on one planar square: the other pose.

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
   Gaussian pixel noise, ``w_i = exp(-(S_i - S_0) / 2 s^2) / (1 + sum_j exp(-(S_j - S_0) / 2 s^2))``
   (``S`` the sum of squared corner residuals, ``s`` the pixel noise times the a-posteriori
   variance factor's square root, at least the pixel noise);
3. the frame's covariance becomes that of the mixture about the solved pose,
   ``C + sum_i w_i d_i d_i^T``, ``d_i`` the alternative's offset in the covariance's own
   coordinates (rotation vector, then the position offset, both in the solved camera frame).

The tag's own uncertainty is already in ``C``: the single-camera graph's frame covariances are the
marginals, the tags' joint covariance included (:mod:`vispose.tagslam.graph_cov`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.tagslam.geometry import refine_camera_poses
from vispose.tagslam.observations import Observations
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T, matrix_to_rotvec, rotation_angle
from vispose.typing import F64

#: candidates whose RMS on the frame's kept corners exceeds this (px) are not refined
CAP_PX = 10.0
#: an alternative closer than this (degrees) to the solved pose, or to another one, is the same minimum
MIN_ROTATION_DEG = 2.0


@dataclass(frozen=True)
class Alternatives:
    """The other local minima of one frame's pose: ``world_T_cam`` ``(A, 4, 4)`` and the sums of
    squared corner residuals (px^2) of each ``(A,)`` and of the solved pose (``sq_solved``)."""

    world_T_cam: F64
    sq: F64
    sq_solved: float


def frame_alternatives(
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
) -> Alternatives:
    """The alternative camera poses of one frame that sees K tags.

    ``world_T_cam`` (4, 4) the solved pose; per tag: ``world_T_tag`` (K, 4, 4) the solved map,
    ``cam_T_tag_ippe`` (K, 2, 4, 4) its two IPPE solutions and ``ippe_ok`` (K, 2) which exist,
    ``size`` (K,), ``corners_uv`` (K, 4, 2), ``corner_weight`` (K, 4) 1 for a kept corner, 0 not.
    """
    K = len(size)
    cands = (world_T_tag[:, None] @ invert_T(cam_T_tag_ippe)).reshape(2 * K, 4, 4)[ippe_ok.reshape(-1)]
    corners = tag_corners_tag(1.0)[None] * np.asarray(size, dtype=np.float64)[:, None, None]
    pts = (np.einsum("kij,kmj->kmi", world_T_tag[:, :3, :3], corners) + world_T_tag[:, None, :3, 3]).reshape(-1, 3)
    uv = corners_uv.reshape(-1, 2)
    w = np.asarray(corner_weight, dtype=np.float64).reshape(-1)
    sq_solved = float(_sq(camera, world_T_cam[None], pts, uv, w)[0])
    empty = Alternatives(np.zeros((0, 4, 4)), np.zeros(0), sq_solved)
    if cands.shape[0] == 0 or w.sum() == 0:
        return empty
    rms = np.sqrt(_sq(camera, cands, pts, uv, w) / w.sum())
    cands = cands[rms <= cap_px]
    if cands.shape[0] == 0:
        return empty
    n = cands.shape[0]
    refined = refine_camera_poses(
        camera, cands, np.repeat(pts[None], n, 0), np.repeat(uv[None], n, 0), np.tile(w, (n, 1))
    )
    sq = _sq(camera, refined, pts, uv, w)
    keep: list[int] = []
    for i in np.argsort(sq, kind="stable"):
        if not np.isfinite(sq[i]):
            continue
        seen = [world_T_cam, *(refined[j] for j in keep)]
        if all(np.degrees(rotation_angle(refined[i, :3, :3], T[:3, :3])) > min_rotation_deg for T in seen):
            keep.append(int(i))
    return Alternatives(refined[keep], sq[keep], sq_solved)


def _sq(camera: CameraModel, world_T_cams: F64, pts_world: F64, uv: F64, w: F64) -> F64:
    """Weighted sums of squared corner residuals (px^2) of ``(C, 4, 4)`` poses (inf where a
    kept corner leaves the model's field of view)."""
    cam_T_world = invert_T(world_T_cams)
    p = pts_world[None] @ np.swapaxes(cam_T_world[:, :3, :3], 1, 2) + cam_T_world[:, None, :3, 3]
    proj, ok = camera.project_valid(p.reshape(-1, 3))
    r2 = np.sum((proj.reshape(p.shape[0], -1, 2) - uv[None]) ** 2, axis=-1)
    ok = ok.reshape(p.shape[0], -1) | (w[None] == 0)
    return np.where(np.all(ok, axis=1), np.sum(np.where(w[None] > 0, r2 * w[None], 0.0), axis=1), np.inf)


def mixture_weights(sq_solved: float, sq: F64, sigma_px: float) -> F64:
    """The probabilities ``(A,)`` of the alternatives (the solved pose takes the rest), from their
    fits against the solved pose's under Gaussian pixel noise ``sigma_px``."""
    if len(sq) == 0:
        return np.zeros(0)
    logit = -(np.asarray(sq, dtype=np.float64) - sq_solved) / (2.0 * sigma_px**2)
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
    """``cov`` (6x6, rotation first, camera frame) widened to the mixture of the solved pose and
    its alternatives about the solved pose: ``cov + sum_i w_i d_i d_i^T``."""
    w = mixture_weights(alt.sq_solved, alt.sq, sigma_px)
    if w.size == 0:
        return cov
    d = offsets(world_T_cam, alt.world_T_cam)
    return np.asarray(cov + (d * w[:, None]).T @ d)


def inflate_ambiguous_frames(out: Any, obs: Observations, camera: CameraModel, pixel_noise: float) -> int:
    """Widen ``out.cam_cov`` (a solved :class:`~vispose.tagslam.graph.GraphResult`) where a frame's
    pose has other minima (see the module docstring); returns how many frames were widened."""
    sigma = pixel_noise * float(np.sqrt(max(out.variance_factor, 1.0)))
    used = np.asarray(out.used, dtype=bool)
    corner_w = np.ones((len(obs), 4)) if out.corner_used is None else np.asarray(out.corner_used, dtype=np.float64)
    by_frame: dict[int, list[int]] = {}
    for i in np.flatnonzero(used):
        by_frame.setdefault(int(obs.frame[i]), []).append(int(i))
    widened = 0
    for f, cov in list(out.cam_cov.items()):
        idx = np.asarray(by_frame.get(int(f), []), dtype=np.int64)
        T = out.world_T_cam.get(f)
        if idx.size == 0 or T is None:
            continue
        W = np.stack([out.world_T_tag[int(t)] for t in obs.tag[idx]])
        alt = frame_alternatives(
            camera,
            T,
            W,
            obs.ippe[idx],
            np.isfinite(obs.ippe_rms[idx]),
            obs.size[idx],
            obs.corners_uv[idx],
            corner_w[idx],
        )
        if len(alt.sq):
            out.cam_cov[f] = inflated_covariance(cov, T, alt, sigma)
            widened += 1
    return widened


__all__ = [
    "Alternatives",
    "frame_alternatives",
    "inflate_ambiguous_frames",
    "inflated_covariance",
    "mixture_weights",
    "offsets",
]
