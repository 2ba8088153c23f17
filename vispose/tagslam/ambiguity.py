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
marginals, the tags' joint covariance included (:mod:`vispose.tagslam.covariance`).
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
    """The alternative camera poses of F frames at once, each seeing up to K tags (padded to K).

    ``world_T_cam`` (F, 4, 4) the solved poses; per frame and tag: ``world_T_tag`` (F, K, 4, 4)
    the solved map, ``cam_T_tag_ippe`` (F, K, 2, 4, 4) its two IPPE solutions and ``ippe_ok``
    (F, K, 2) which exist, ``size`` (F, K), ``corners_uv`` (F, K, 4, 2), ``corner_weight``
    (F, K, 4) 1 for a kept corner, 0 not (0 on padding, whose ``ippe_ok`` is False). One frame:
    give each array with a leading axis of 1 and take ``[0]``."""
    F, K = size.shape
    cands = (world_T_tag[:, :, None] @ invert_T(cam_T_tag_ippe)).reshape(F, 2 * K, 4, 4)
    corners = tag_corners_tag(1.0)[None, None] * np.asarray(size, dtype=np.float64)[..., None, None]
    pts = np.einsum("fkij,fkmj->fkmi", world_T_tag[..., :3, :3], corners) + world_T_tag[..., None, :3, 3]
    pts, uv = pts.reshape(F, 4 * K, 3), corners_uv.reshape(F, 4 * K, 2)
    w = np.asarray(corner_weight, dtype=np.float64).reshape(F, 4 * K)
    sq_solved = _sq(camera, world_T_cam[:, None], pts, uv, w)[:, 0]
    n_w = np.maximum(w.sum(axis=1), 1.0)
    rms = np.sqrt(_sq(camera, cands, pts, uv, w) / n_w[:, None])
    far = np.degrees(rotation_angle(cands[..., :3, :3], world_T_cam[:, None, :3, :3])) > min_rotation_deg
    fr, cj = np.nonzero(ippe_ok.reshape(F, 2 * K) & far & (rms <= cap_px) & (w.sum(axis=1) > 0)[:, None])
    out = [Alternatives(np.zeros((0, 4, 4)), np.zeros(0), float(sq_solved[f])) for f in range(F)]
    if fr.size == 0:
        return out
    refined = refine_camera_poses(camera, cands[fr, cj], pts[fr], uv[fr], w[fr])
    sq = _sq(camera, refined[:, None], pts[fr], uv[fr], w[fr])[:, 0]
    for f in np.unique(fr):
        rows = np.flatnonzero(fr == f)
        keep: list[int] = []
        for i in rows[np.argsort(sq[rows], kind="stable")]:
            seen = [world_T_cam[f], *(refined[j] for j in keep)]
            if np.isfinite(sq[i]) and all(
                np.degrees(rotation_angle(refined[i, :3, :3], T[:3, :3])) > min_rotation_deg for T in seen
            ):
                keep.append(int(i))
        out[f] = Alternatives(refined[keep], sq[keep], float(sq_solved[f]))
    return out


def _sq(camera: CameraModel, world_T_cams: F64, pts_world: F64, uv: F64, w: F64) -> F64:
    """Weighted sums of squared corner residuals (px^2) ``(F, C)`` of poses ``(F, C, 4, 4)`` on
    each frame's points ``(F, N, 3)``, pixels ``(F, N, 2)`` and weights ``(F, N)`` (inf where a
    kept corner leaves the model's field of view)."""
    cam_T_world = invert_T(world_T_cams)
    p = pts_world[:, None] @ np.swapaxes(cam_T_world[..., :3, :3], -1, -2) + cam_T_world[..., None, :3, 3]
    proj, ok = camera.project_valid(p.reshape(-1, 3))
    r2 = np.sum((proj.reshape(p.shape[:-1] + (2,)) - uv[:, None]) ** 2, axis=-1)
    kept = w[:, None] > 0
    ok = ok.reshape(p.shape[:-1]) | ~kept
    return np.where(np.all(ok, axis=-1), np.sum(np.where(kept, r2 * w[:, None], 0.0), axis=-1), np.inf)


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
    frames = [f for f in out.cam_cov if by_frame.get(int(f)) and f in out.world_T_cam]
    if not frames:
        return 0
    K = max(len(by_frame[int(f)]) for f in frames)
    idx = np.zeros((len(frames), K), dtype=np.int64)
    mask = np.zeros((len(frames), K), dtype=bool)
    for r, f in enumerate(frames):
        ii = by_frame[int(f)]
        idx[r], idx[r, : len(ii)], mask[r, : len(ii)] = ii[0], ii, True  # padding repeats a real one
    W = np.stack([out.world_T_tag[int(t)] for t in obs.tag[idx.ravel()]]).reshape(len(frames), K, 4, 4)
    alts = batch_alternatives(
        camera,
        np.stack([out.world_T_cam[f] for f in frames]),
        W,
        obs.ippe[idx],
        np.isfinite(obs.ippe_rms[idx]) & mask[..., None],
        obs.size[idx],
        obs.corners_uv[idx],
        corner_w[idx] * mask[..., None],
    )
    widened = 0
    for f, alt in zip(frames, alts):
        if len(alt.sq):
            out.cam_cov[f] = inflated_covariance(out.cam_cov[f], out.world_T_cam[f], alt, sigma)
            widened += 1
    return widened


__all__ = [
    "Alternatives",
    "batch_alternatives",
    "inflate_ambiguous_frames",
    "inflated_covariance",
    "mixture_weights",
    "offsets",
]
