"""Per-frame quality (the ``quality.csv`` rows the annotator flags frames with) and interpolation.

A frame is *ambiguous* when, with the final tag map, a camera pose with a clearly different
rotation (another IPPE branch of one of its tags) explains its corners nearly as well as the
chosen one: typically a single small or frontal tag. Flags (``;``-separated, empty = fine):

* ``no_pose``: detections, but no pose (no tag connected to the anchor, or all rejected);
* ``no_tags``: no usable detection at all;
* ``high_rms``: corner RMS above ``flag_rms_px``;
* ``large_sigma``: marginal position / rotation sigma above the limits;
* ``ambiguous``: ambiguous and not settled by a reliable neighbouring frame;
* ``interpolated``: the pose was filled by slerp (``--interpolate``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.tagslam.geometry import corner_rms
from vispose.tagslam.graph import GraphResult
from vispose.tagslam.init import InitResult
from vispose.tagslam.observations import Observations
from vispose.tagslam.tum import pose_sigmas
from vispose.transforms import interpolate_T, invert_T, rotation_angle
from vispose.typing import F64

QUALITY_HEADER = (
    "image",
    "n_tags",
    "rms_px",
    "max_px",
    "single_tag",
    "ambiguous",
    "interpolated",
    "position_sigma_m",
    "rotation_sigma_deg",
    "flag",
)


@dataclass
class FrameQuality:
    image: str
    n_tags: int
    rms_px: float
    max_px: float
    single_tag: bool
    ambiguous: bool
    interpolated: bool
    position_sigma_m: float
    rotation_sigma_deg: float
    flag: str

    def add_flag(self, reason: str) -> None:
        self.flag = reason if not self.flag else f"{self.flag};{reason}"


def _alternative_fits(
    obs: Observations, idx: NDArray[np.int64], world_T_cam: F64, tags: Mapping[int, F64], camera: CameraModel, opt: Any
) -> bool:
    """Whether another IPPE branch gives a camera pose (> alt_rotation_deg away) fitting nearly as well."""
    io = opt.init
    W = np.stack([tags[int(t)] for t in obs.tag[idx]])
    cands = (W[:, None] @ invert_T(obs.ippe[idx]))[np.isfinite(obs.ippe_rms[idx])]
    all_T = np.concatenate([world_T_cam[None], cands], axis=0)
    rms = corner_rms(camera, invert_T(all_T)[:, None] @ W[None], obs.size[idx][None], obs.corners_uv[idx][None])
    scores = np.median(np.minimum(rms, io.cap_px), axis=1)  # median: one bad tag does not make a frame ambiguous
    far = np.degrees(rotation_angle(all_T[1:, :3, :3], world_T_cam[None, :3, :3])) > io.alt_rotation_deg
    limit = io.ambiguity_ratio * (scores[0] + io.ambiguity_floor_px) - io.ambiguity_floor_px
    return bool(np.any(far & (scores[1:] <= limit)))


def assess_frames(
    names: Sequence[str], obs: Observations, init: InitResult, graph: GraphResult, camera: CameraModel, opt: Any
) -> list[FrameQuality]:
    """One :class:`FrameQuality` per frame (``opt``: the run's TagSlamOptions)."""
    by_frame: dict[int, list[int]] = {}
    for i, f in enumerate(obs.frame):
        by_frame.setdefault(int(f), []).append(i)
    out = []
    for f, name in enumerate(names):
        idx_all = np.asarray(by_frame.get(f, []), dtype=np.int64)
        idx = idx_all[graph.used[idx_all]] if idx_all.size else idx_all
        T = graph.world_T_cam.get(f)
        if T is None or idx.size == 0:
            q = FrameQuality(name, 0, math.nan, math.nan, False, False, False, math.nan, math.nan, "")
            q.add_flag("no_pose" if idx_all.size else "no_tags")
            out.append(q)
            continue
        res = graph.residuals_px[idx]
        if graph.corner_used is not None:
            res = res[graph.corner_used[idx]]
        rms = float(np.sqrt(np.mean(res**2)))
        cov = graph.cam_cov.get(f)
        pos_sigma, rot_sigma = pose_sigmas(cov) if cov is not None else (math.nan, math.nan)
        mapped = idx[np.isin(obs.tag[idx], np.fromiter(graph.world_T_tag, dtype=np.int64))]  # not moving bodies'
        ambiguous = mapped.size > 0 and _alternative_fits(obs, mapped, T, graph.world_T_tag, camera, opt)
        q = FrameQuality(
            name, int(idx.size), rms, float(np.max(res)), idx.size == 1, ambiguous, False, pos_sigma, rot_sigma, ""
        )
        if rms > opt.flag_rms_px:
            q.add_flag("high_rms")
        if not (pos_sigma <= opt.flag_position_sigma_m and rot_sigma <= opt.flag_rotation_sigma_deg):
            q.add_flag("large_sigma")
        fi = init.frames.get(f)
        if ambiguous and not (fi is not None and fi.resolved_by_time):
            q.add_flag("ambiguous")
        out.append(q)
    return out


def interpolate_missing(
    names: Sequence[str], world_T_cam: Mapping[str, F64], quality: list[FrameQuality]
) -> dict[str, F64]:
    """Fill pose-less frames between two posed ones by slerp / linear interpolation (marked)."""
    posed = [i for i, n in enumerate(names) if n in world_T_cam]
    out = dict(world_T_cam)
    for a, b in itertools.pairwise(posed):
        for i in range(a + 1, b):
            s = (i - a) / (b - a)
            out[names[i]] = interpolate_T(world_T_cam[names[a]], world_T_cam[names[b]], s)
            quality[i].interpolated = True
            quality[i].add_flag("interpolated")
    return {n: out[n] for n in names if n in out}


__all__ = ["QUALITY_HEADER", "FrameQuality", "assess_frames", "interpolate_missing"]
