"""TagSLAM's rejections of observations and frames, as its ``tagslam_parameters`` define them;
each dropped item is counted with its reason for the run summary.

* ``minimum_viewing_angle`` (degrees; TagSLAM's ``init_pose::pose_from_4``): a tag whose pose
  from its own four corners has a viewing angle (:func:`viewing_angle_deg`) below it gives no
  pose, so it initialises nothing, yet joins the solve where other observations pose its stamp
  and tag: not a drop, applied with the ambiguity rule by :mod:`vispose.tagslam.flip_risk`.
* ``minimum_tag_area`` (px², TagSLAM's ``TagSLAM::processTags``, shoelace area of the detected
  corners): smaller tags are not used. :func:`drop_small`.
* ``max_subgraph_error`` (TagSLAM's ``GraphUpdater``): a frame's new factors are first optimized
  on their own, the values already known held by priors of ``subgraph_abs_prior_*_noise``; if
  the largest error of one factor (GTSAM's ``0.5 * chi^2``; one tag projection: its 8 corner
  coordinates at ``pixel_noise``) is at or above the limit, the frame's factors are thrown away.
  Here (a batch) the same error of each observation is taken from the solve of the whole
  problem (:func:`frames_above`); the batch holds the map tighter than TagSLAM's subgraph
  priors, so an observation's error there is at least its subgraph error, and only the stamps
  it flags are re-tested on their own as TagSLAM tests them
  (:func:`vispose.tagslam.amnesia.subgraph_error`, stopping once the answer is certain); those
  still at or above the limit are thrown away and the problem solved again, once.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.tagslam.filters import quad_area
from vispose.tagslam.observations import Observations
from vispose.tagslam.rig_graph import RigProblem, RigResult
from vispose.tagslam.tagslam_config import TagslamConfig
from vispose.typing import F64

SMALL = "smaller than minimum_tag_area"
SUBGRAPH = "in frames above max_subgraph_error"


@dataclass
class FrameDrops:
    """Per reason, per camera name: how many observations were dropped; and the stamps thrown
    away above ``max_subgraph_error``."""

    by_reason: dict[str, Counter[str]] = field(default_factory=dict)
    stamps: list[int] = field(default_factory=list)

    def add(self, reason: str, camera: str, n: int) -> None:
        if n:
            self.by_reason.setdefault(reason, Counter())[camera] += n

    def lines(self, settings: dict[str, float]) -> list[str]:
        """One summary line per reason (``settings``: reason -> the limit, for the words)."""
        out = []
        for reason, per in self.by_reason.items():
            cams = ", ".join(f"{c} {n}" for c, n in sorted(per.items()))
            extra = f"; {len(self.stamps)} stamps thrown away" if reason == SUBGRAPH else ""
            out.append(f"observations dropped {reason} ({settings[reason]:g}): {sum(per.values())} ({cams}){extra}")
        return out


def viewing_angle_deg(obs: Observations) -> F64:
    """Per observation: the angle (degrees) between the line of sight to the tag's centre and the
    tag's plane, from its best IPPE ``cam_T_tag`` (90: head-on, 0: edge-on)."""
    T = obs.ippe[:, 0]
    normal = T[:, :3, 2]
    ray = T[:, :3, 3] / np.maximum(np.linalg.norm(T[:, :3, 3], axis=1, keepdims=True), 1e-12)
    cos = np.clip(np.abs(np.sum(normal * ray, axis=1)), 0.0, 1.0)
    return np.asarray(np.degrees(np.arcsin(cos)), dtype=np.float64)


def _keep(prob: RigProblem, keep: Sequence[NDArray[np.bool_]]) -> RigProblem:
    return replace(prob, obs=[o.subset(k) for o, k in zip(prob.obs, keep)])


def drop_small(prob: RigProblem, min_area_px: float, names: Sequence[str], drops: FrameDrops) -> RigProblem:
    """The problem without the observations whose corners span less than ``min_area_px``."""
    if min_area_px <= 0:
        return prob
    return replace(prob, obs=_large(prob.obs, min_area_px, names, drops))


def _large(
    obs: Sequence[Observations], min_area_px: float, names: Sequence[str], drops: FrameDrops
) -> list[Observations]:
    """Per camera, its observations whose corners span at least ``min_area_px`` (the others counted)."""
    keep = [np.array([quad_area(uv) >= min_area_px for uv in o.corners_uv], dtype=bool) for o in obs]
    for name, k in zip(names, keep):
        drops.add(SMALL, name, int(np.sum(~k)))
    return [o.subset(k) for o, k in zip(obs, keep)]


def observation_errors(res: RigResult, pixel_noise: float) -> list[F64]:
    """Per camera, per observation: GTSAM's error of its tag projection, ``0.5 * sum over the 4
    corners of |r|^2 / pixel_noise^2`` (nan where it has no residual)."""
    return [0.5 * np.sum(r**2, axis=1) / pixel_noise**2 for r in res.residuals_px]


def frames_above(
    prob: RigProblem,
    res: RigResult,
    limit: float,
    pixel_noise: float,
    withheld: Sequence[NDArray[np.bool_]] | None = None,
) -> tuple[list[int], list[NDArray[np.bool_]]]:
    """The stamps with a used observation whose error (:func:`observation_errors`) is at or above
    ``limit``, and per camera the mask of the observations to keep (those stamps' removed). The
    observations ``withheld`` from initialisation (:mod:`vispose.tagslam.flip_risk`) are not
    judged: TagSLAM's subgraph optimises only the factors that initialised a value or measure
    known ones, and adds those without a pose to the full graph afterwards, unjudged."""
    if not math.isfinite(limit):
        return [], [np.ones(len(o), dtype=bool) for o in prob.obs]
    bad: set[int] = set()
    skip = withheld if withheld is not None else [np.zeros(len(o), dtype=bool) for o in prob.obs]
    for o, u, e, w in zip(prob.obs, res.used, observation_errors(res, pixel_noise), skip):
        with np.errstate(invalid="ignore"):
            hit = u & ~w & (e >= limit)
        bad.update(int(f) for f in o.frame[hit])
    stamps = sorted(bad)
    return stamps, not_at_stamps(prob, stamps)


def not_at_stamps(prob: RigProblem, stamps: Sequence[int]) -> list[NDArray[np.bool_]]:
    """Per camera the mask of the observations not at ``stamps``."""
    return [~np.isin(o.frame, list(stamps)) for o in prob.obs]


def without_frames(
    prob: RigProblem, keep: Sequence[NDArray[np.bool_]], names: Sequence[str], drops: FrameDrops
) -> RigProblem:
    """The problem less the observations ``keep`` leaves out (counted under :data:`SUBGRAPH`)."""
    for name, k in zip(names, keep):
        drops.add(SUBGRAPH, name, int(np.sum(~k)))
    return _keep(prob, keep)


def prefilter(
    obs: Sequence[Observations], cfg: TagslamConfig, names: Sequence[str], drops: FrameDrops
) -> list[Observations]:
    """Per camera, its observations less those ``minimum_tag_area`` drops (before initialisation;
    counted in ``drops``); a camera left without any of its observations is an error naming the count."""
    out = _large(obs, cfg.minimum_tag_area_px, names, drops) if cfg.minimum_tag_area_px > 0 else list(obs)
    for name, o, kept in zip(names, obs, out):
        if len(o) and not len(kept):
            raise VisposeError(
                f"none of camera {name}'s {len(o)} tag observations is used: {len(o)} {SMALL}"
                f" ({cfg.minimum_tag_area_px:g} px^2)",
                path=cfg.source,
                hint="lower minimum_tag_area in tagslam_parameters, or solve without the camera (--camera-name)",
            )
    return out


def unseen_bodies(cfg: TagslamConfig, prob: RigProblem) -> list[str]:
    """Bodies with tags (listed, or the default body) of which no observation is left: they get
    no pose and none of their tags is mapped."""
    seen = set()
    for o in prob.obs:
        for t in {int(t) for t in o.tag}:
            b = cfg.body_of_tag(t)
            if b is not None:
                seen.add(b.name)
    return [b.name for b in cfg.bodies if (b.tags or b.name == cfg.default_body) and b.name not in seen]


def drop_lines(cfg: TagslamConfig, drops: FrameDrops) -> list[str]:
    """The summary lines of ``drops`` with the config's limits."""
    limits = {SMALL: cfg.minimum_tag_area_px, SUBGRAPH: cfg.max_subgraph_error}
    return drops.lines(limits)


__all__ = [
    "SMALL",
    "SUBGRAPH",
    "FrameDrops",
    "drop_lines",
    "drop_small",
    "frames_above",
    "not_at_stamps",
    "observation_errors",
    "prefilter",
    "unseen_bodies",
    "viewing_angle_deg",
    "without_frames",
]
