"""Initial tag map and camera poses: the step that decides whether tag SLAM succeeds.

A square tag seen by one camera has two planar-pose solutions (IPPE) that may explain its
corners almost equally well; a naive chain of "best PnP" poses leaves flipped tags the optimizer
cannot undo. So:

1. every observation keeps both IPPE_SQUARE solutions, scored by RMS reprojection in raw pixels
   (:mod:`vispose.tagslam.observations`);
2. a camera pose is chosen among the candidates that every visible known tag offers (both
   solutions each), scored on *all* its visible known tags (capped per tag, so one bad detection
   cannot decide), then refined in raw pixels; a frame is *ambiguous* when a candidate with a
   clearly different rotation scores nearly as well;
3. the tag map grows outward from the anchor / known tags: each round scores every unmapped tag's
   candidates (both IPPE solutions of its least ambiguous observations, placed by reliable
   cameras) on all reliable frames that see it, and adds the best-supported tag;
4. ambiguous frames take the plausible candidate closest in rotation to their nearest reliable
   frame in time.
"""

from __future__ import annotations

import bisect
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.tagslam.geometry import corner_rms, points_rms, refine_camera_poses, refine_pose
from vispose.tagslam.observations import Observations
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T, rotation_angle
from vispose.typing import F64

#: added to the score of a tag seen only from ambiguous frames: such tags join the map last (a
#: camera posed from one tag seen nearly head-on may be the flipped solution, and a tag placed
#: from it takes the whole map built on it with it: TagSLAM's test_8, 50 degrees)
_AMBIGUOUS_ONLY = 1e3


@dataclass(frozen=True)
class InitOptions:
    cap_px: float = 10.0  # per-observation error cap in candidate scores
    inlier_px: float = 3.0
    ambiguity_ratio: float = 3.0  # an alternative within this factor (after the floor) is ambiguous
    ambiguity_floor_px: float = 0.3
    alt_rotation_deg: float = 5.0
    max_seeds: int = 6
    max_scoring: int = 60
    max_time_gap: int = 50  # frames: how far the temporal disambiguation may look


@dataclass
class FrameInit:
    world_T_cam: F64
    score_px: float
    n_tags: int
    ambiguous: bool
    resolved_by_time: bool = False
    plausible: list[F64] = field(default_factory=list)  # candidate world_T_cam that score nearly as well


@dataclass
class InitResult:
    world_T_tag: dict[int, F64]
    frames: dict[int, FrameInit]
    order: list[int]  # tags in the order they joined the map
    unposed_frames: list[int]  # frames with observations but no mapped tag
    unmapped_tags: list[int]  # tags never connected to the known tags

    @property
    def world_T_cam(self) -> dict[int, F64]:
        return {f: fi.world_T_cam for f, fi in self.frames.items()}


def _world_corners(world_T_tag: F64, size: F64) -> F64:
    """World points ``(n, 4, 3)`` of tag corners for poses ``(n, 4, 4)`` and sizes ``(n,)``."""
    c = tag_corners_tag(1.0)[None] * size[:, None, None]
    return np.einsum("nij,nkj->nki", world_T_tag[:, :3, :3], c) + world_T_tag[:, None, :3, 3]


def _rms_under(camera: CameraModel, cam_T_world: F64, pts_world: F64, uv: F64) -> F64:
    """Corner RMS ``(F, C, K)`` of each frame's K tags (world corners ``(F, K, 4, 3)``, pixels
    ``(F, K, 4, 2)``) under C candidate poses per frame ``(F, C, 4, 4)``: the points moved once
    per pose (:func:`~vispose.tagslam.geometry.points_rms`), not through a 4x4 product per tag."""
    F, C, K = len(pts_world), cam_T_world.shape[1], pts_world.shape[1]
    flat = pts_world.reshape(F, 1, 4 * K, 3)
    cam = flat @ np.swapaxes(cam_T_world[..., :3, :3], -1, -2) + cam_T_world[..., None, :3, 3]
    return points_rms(camera, cam.reshape(F, C, K, 4, 3), uv[:, None])


def _median_of(values: F64, valid: NDArray[np.bool_]) -> F64:
    """The median over the last axis of the ``valid`` entries of (finite) ``values``, nan where
    none is: ``np.nanmedian`` of the masked array, bit for bit, without its per-row masked
    sort and all-NaN warnings (test_20's initialisation called it on 180 arrays of up to 10^6)."""
    n = valid.sum(axis=-1)
    ordered = np.sort(np.where(valid, values, np.inf), axis=-1)
    lo = np.take_along_axis(ordered, np.maximum((n - 1) // 2, 0)[..., None], axis=-1)[..., 0]
    hi = np.take_along_axis(ordered, np.maximum(n // 2, 0)[..., None], axis=-1)[..., 0]
    return np.where(n > 0, (lo + hi) / 2, np.nan)


class _Initializer:
    def __init__(self, obs: Observations, known: Mapping[int, F64], camera: CameraModel, options: InitOptions) -> None:
        self.obs = obs
        self.camera = camera
        self.opt = options
        self.world_T_tag: dict[int, F64] = {int(t): np.asarray(T, dtype=np.float64) for t, T in known.items()}
        self.frames: dict[int, FrameInit] = {}
        order = np.argsort(obs.frame, kind="stable")
        bounds = np.flatnonzero(np.diff(obs.frame[order])) + 1
        self.frame_obs: dict[int, NDArray[np.int64]] = {
            int(obs.frame[g[0]]): g for g in np.split(order, bounds) if g.size
        }
        self.tag_obs: dict[int, NDArray[np.int64]] = {int(t): np.flatnonzero(obs.tag == t) for t in np.unique(obs.tag)}
        self._tags = np.unique(obs.tag)
        self._tag_index = np.searchsorted(self._tags, obs.tag)  # per observation: its tag in _tags
        self.order: list[int] = []

    def _known_mask(self, idx: NDArray[np.int64]) -> NDArray[np.bool_]:
        return self._known_table()[self._tag_index[idx]]

    def _known_table(self) -> NDArray[np.bool_]:
        """Per observed tag id (``self._tags``): whether it is in the map; looked up through
        ``self._tag_index`` instead of an ``np.isin`` per frame (49,000 calls on test_20)."""
        return np.isin(self._tags, np.fromiter(self.world_T_tag, dtype=np.int64))

    # -- cameras ----------------------------------------------------------------------------------

    def pose_frames(self, frames: list[int]) -> None:
        """(Re)pose ``frames`` from their visible known tags, all in one batch."""
        o, opt = self.obs, self.opt
        rows = []
        known = self._known_table()
        for f in frames:
            idx = self.frame_obs[f]
            idx = idx[known[self._tag_index[idx]]]
            if idx.size:
                rows.append((f, idx))
        if not rows:
            return
        F, K = len(rows), max(r[1].size for r in rows)
        idx = np.zeros((F, K), dtype=np.int64)
        mask = np.zeros((F, K), dtype=bool)
        for r, (_, ii) in enumerate(rows):
            idx[r] = ii[0]  # padding repeats a real observation of the row; the mask hides it
            idx[r, : ii.size] = ii
            mask[r, : ii.size] = True
        nan = np.full((4, 4), np.nan)
        table = np.stack([self.world_T_tag.get(int(t), nan) for t in self._tags])  # per tag in _tags
        W = table[self._tag_index[idx]]  # (F, K, 4, 4): only mapped tags (the padding repeats one)
        size, uv = o.size[idx], o.corners_uv[idx]
        corners = tag_corners_tag(1.0)[None, None] * size[..., None, None]  # (F, K, 4, 3)
        pts = np.einsum("fkij,fkmj->fkmi", W[..., :3, :3], corners) + W[..., None, :3, 3]  # world
        cands = (W[:, :, None] @ invert_T(o.ippe[idx])).reshape(F, 2 * K, 4, 4)
        cand_ok = np.repeat(mask, 2, axis=1) & np.isfinite(o.ippe_rms[idx]).reshape(F, 2 * K)
        rms = _rms_under(self.camera, invert_T(cands), pts, uv)  # (F, 2K, K)
        n = mask.sum(axis=1)
        scores = (np.minimum(rms, opt.cap_px) * mask[:, None]).sum(axis=2) / n[:, None]
        scores = np.where(cand_ok, scores, np.inf)
        b = np.argmin(scores, axis=1)
        ar = np.arange(F)
        best, best_rms = cands[ar, b], rms[ar, b]  # (F, 4, 4), (F, K)
        min_rms = np.min(np.where(mask, best_rms, np.inf), axis=1)
        inl = mask & (best_rms < np.maximum(opt.inlier_px, 2.0 * min_rms)[:, None])
        weight = np.repeat(inl, 4, axis=1).astype(np.float64)
        T = refine_camera_poses(self.camera, best, pts.reshape(F, 4 * K, 3), uv.reshape(F, 4 * K, 2), weight)
        rms_T = _rms_under(self.camera, invert_T(T)[:, None], pts, uv)[:, 0]  # (F, K)
        score_T = (np.minimum(rms_T, opt.cap_px) * mask).sum(axis=1) / n
        worse = ~(score_T <= scores[ar, b])  # refinement made it worse (outliers): keep the candidate
        T[worse], score_T[worse] = best[worse], scores[ar, b][worse]
        # ambiguity on medians, so that one bad detection does not make a many-tag frame ambiguous
        med_c = _median_of(np.minimum(rms, opt.cap_px), mask[:, None] & cand_ok[..., None])  # nan: padding
        med_T = _median_of(np.minimum(rms_T, opt.cap_px), mask)
        limit = opt.ambiguity_ratio * (med_T + opt.ambiguity_floor_px) - opt.ambiguity_floor_px
        far = np.degrees(rotation_angle(cands[..., :3, :3], T[:, None, :3, :3])) > opt.alt_rotation_deg
        plausible = far & cand_ok & (np.nan_to_num(med_c, nan=np.inf) <= limit[:, None])
        for r, (f, _) in enumerate(rows):
            if not cand_ok[r].any():  # its known tags offer no pose (vispose.tagslam.flip_risk): not posed
                continue
            alts = list(cands[r][plausible[r]])
            self.frames[f] = FrameInit(T[r], float(score_T[r]), int(n[r]), bool(alts), False, alts)

    def _camera_residual(self, idx: NDArray[np.int64]) -> Any:
        o = self.obs
        W = np.stack([self.world_T_tag[int(t)] for t in o.tag[idx]])
        pts_world = _world_corners(W, o.size[idx]).reshape(-1, 3)
        return pts_world, o.corners_uv[idx].reshape(-1, 2)

    def _score_cameras(self, world_T_cams: F64, idx: NDArray[np.int64]) -> F64:
        """RMS (C, n) of the n observations ``idx`` under C camera poses."""
        o = self.obs
        W = np.stack([self.world_T_tag[int(t)] for t in o.tag[idx]])
        cam_T_tag = invert_T(world_T_cams)[:, None] @ W[None]
        return corner_rms(self.camera, cam_T_tag, o.size[idx][None], o.corners_uv[idx][None])

    # -- tags -------------------------------------------------------------------------------------

    def _tag_candidates(self, t: int) -> tuple[F64, float, int, NDArray[np.int64], bool] | None:
        """The best pose of tag ``t`` from its posed frames: pose, score, support, inliers and
        whether it comes from reliable (not ambiguous) frames."""
        o, opt = self.obs, self.opt
        idx = np.array([i for i in self.tag_obs[t] if int(o.frame[i]) in self.frames], dtype=np.int64)
        if idx.size == 0:
            return None
        reliable = np.array([not self.frames[int(o.frame[i])].ambiguous for i in idx])
        from_reliable = bool(np.any(reliable))
        if from_reliable:
            idx = idx[reliable]
        floor = opt.ambiguity_floor_px
        offer = idx[np.isfinite(o.ippe_rms[idx, 0])]  # observations without a pose (flip_risk) place no tag
        if offer.size == 0:
            return None
        gap = (o.ippe_rms[offer, 1] + floor) / (o.ippe_rms[offer, 0] + floor)
        seeds = offer[np.argsort(-gap, kind="stable")[: opt.max_seeds]]
        cam = np.stack([self.frames[int(o.frame[i])].world_T_cam for i in seeds])
        cands = (cam[:, None] @ o.ippe[seeds])[np.isfinite(o.ippe_rms[seeds])]
        score_idx = (
            idx if idx.size <= opt.max_scoring else idx[np.linspace(0, idx.size - 1, opt.max_scoring).astype(int)]
        )
        cam_T_world = invert_T(np.stack([self.frames[int(o.frame[i])].world_T_cam for i in score_idx]))
        rms = corner_rms(
            self.camera, cam_T_world[None] @ cands[:, None], o.size[score_idx][None], o.corners_uv[score_idx][None]
        )
        scores = np.minimum(rms, opt.cap_px).mean(axis=1)
        b = int(np.argmin(scores))
        inliers = score_idx[rms[b] < opt.inlier_px]
        return cands[b], float(scores[b]), int(inliers.size), inliers, from_reliable

    def _refine_tag(self, T0: F64, idx: NDArray[np.int64]) -> F64:
        if idx.size == 0:
            return T0
        o = self.obs
        cam_T_world = invert_T(np.stack([self.frames[int(o.frame[i])].world_T_cam for i in idx]))
        c = tag_corners_tag(1.0)[None] * o.size[idx][:, None, None]  # (n, 4, 3)
        uv = o.corners_uv[idx]
        cam = self.camera

        def residual(world_T_tags: F64) -> F64:
            M = cam_T_world[None] @ world_T_tags[:, None]  # (K, n, 4, 4)
            pts = np.einsum("knij,nmj->knmi", M[..., :3, :3], c) + M[..., None, :3, 3]
            proj = cam.project(pts.reshape(-1, 3)).reshape(*pts.shape[:-1], 2)
            return (proj - uv[None]).reshape(len(world_T_tags), -1)

        T = refine_pose(residual, T0, iterations=5)
        before = corner_rms(self.camera, cam_T_world @ T0[None], o.size[idx], uv)
        after = corner_rms(self.camera, cam_T_world @ T[None], o.size[idx], uv)
        return T if np.median(after) <= np.median(before) else T0

    def grow(self) -> None:
        self.pose_frames(list(self.frame_obs))
        cache: dict[int, tuple[int, Any]] = {}
        while True:
            posed = np.zeros(int(self.obs.frame.max()) + 1 if len(self.obs) else 0, dtype=bool)
            posed[list(self.frames)] = True
            best: tuple[float, int, Any] | None = None
            for t, tidx in self.tag_obs.items():
                if t in self.world_T_tag:
                    continue
                n_posed = int(posed[self.obs.frame[tidx]].sum())
                if n_posed == 0:
                    continue
                if t not in cache or cache[t][0] != n_posed:
                    cache[t] = (n_posed, self._tag_candidates(t))
                res = cache[t][1]
                if res is None:
                    continue
                _, score, support, _, from_reliable = res
                key = score + (self.opt.cap_px if support == 0 else 1.0 / support)
                key += 0.0 if from_reliable else _AMBIGUOUS_ONLY
                if best is None or key < best[0]:
                    best = (key, t, res)
            if best is None:
                break
            _, t, (T, _, _, inliers, _) = best
            self.world_T_tag[t] = self._refine_tag(T, inliers)
            self.order.append(t)
            redo = []
            for i in self.tag_obs[t]:
                f = int(self.obs.frame[i])
                fi = self.frames.get(f)
                if fi is None or fi.ambiguous or fi.n_tags < 3:
                    redo.append(f)
            self.pose_frames(redo)
            for f in redo:  # tags seen by a re-posed camera are scored again
                for j in self.frame_obs[f]:
                    cache.pop(int(self.obs.tag[j]), None)

    def resolve_ambiguous(self) -> None:
        reliable = sorted(f for f, fi in self.frames.items() if not fi.ambiguous)
        if not reliable:
            return
        for f, fi in sorted(self.frames.items()):
            if not fi.ambiguous or not fi.plausible:
                continue
            k = bisect.bisect_left(reliable, f)
            near = [reliable[j] for j in (k - 1, k) if 0 <= j < len(reliable)]
            r = min(near, key=lambda x: abs(x - f))
            if abs(r - f) > self.opt.max_time_gap:
                continue
            R_ref = self.frames[r].world_T_cam[:3, :3]
            options = [fi.world_T_cam, *fi.plausible]
            dist = [float(rotation_angle(T[:3, :3], R_ref)) for T in options]
            choice = int(np.argmin(dist))
            if choice > 0:
                idx = self.frame_obs[f]
                idx = idx[self._known_mask(idx)]
                pts, uv = self._camera_residual(idx)
                T = refine_camera_poses(
                    self.camera, options[choice][None], pts[None], uv[None], np.ones((1, len(pts)))
                )[0]
                fi.world_T_cam = T
                fi.score_px = float(np.minimum(self._score_cameras(T[None], idx)[0], self.opt.cap_px).mean())
            fi.resolved_by_time = True


def initialize(
    obs: Observations, known: Mapping[int, F64], camera: CameraModel, options: InitOptions | None = None
) -> InitResult:
    """Initial ``world_T_tag`` and ``world_T_cam`` from observations and the known tag poses."""
    init = _Initializer(obs, known, camera, options or InitOptions())
    if len(obs) == 0:
        return InitResult(dict(init.world_T_tag), {}, [], [], [])
    init.grow()
    init.resolve_ambiguous()
    posed = set(init.frames)
    unposed = sorted(f for f in init.frame_obs if f not in posed)
    unmapped = sorted(t for t in init.tag_obs if t not in init.world_T_tag)
    return InitResult(dict(init.world_T_tag), init.frames, init.order, unposed, unmapped)


__all__ = ["FrameInit", "InitOptions", "InitResult", "initialize"]
