"""From a TagSLAM config and its cameras to a rig problem: which tags count, on which body, with
which priors; detections filtered (squash, remap, hamming, duplicates, ids no body owns).

The moving body carrying the cameras (their ``rig_body``) gets one pose per stamp; tags sit on
static bodies or on other moving bodies (``RigProblem.moving``, each posed per stamp it is seen);
static cameras (a static rig body, ``RigProblem.static_rig``): one rig pose for every stamp, the
moving bodies posed per stamp as before.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.tagslam.bag import BagDetections
from vispose.tagslam.observations import Observations, make_observations
from vispose.tagslam.rig_files import Extrinsic, RigCamera
from vispose.tagslam.rig_graph import FIXED_SIGMA, RigProblem
from vispose.tagslam.tagslam_config import BodySpec, PosePrior, TagslamConfig
from vispose.typing import F64

#: sigma (m, rad) of the identity prior that makes a static rig's frame the map's
_TIGHT = 1e-6


@dataclass
class DropReport:
    squashed: int = 0
    no_body: int = 0
    ignored: int = 0  # ids a body's ignore_tags keeps out of it (listed there, or the default body)
    hamming: int = 0
    duplicate: int = 0
    bad_geometry: int = 0
    kept: int = 0
    unknown_ids: set[int] = field(default_factory=set)

    def line(self) -> str:
        parts = [
            (self.squashed, "squashed by the config"),
            (self.no_body, "ids no body owns (no default_body)"),
            (self.ignored, "ids in a body's ignore_tags"),
            (self.hamming, "above max_hamming_distance (the body's or the top-level one)"),
            (self.duplicate, "ids seen twice in one image (different corners)"),
            (self.bad_geometry, "corners that cannot be undistorted"),
        ]
        return ", ".join(f"{n} {why}" for n, why in parts if n)


def rig_body_of(cfg: TagslamConfig, cams: list[RigCamera]) -> str:
    """The one body carrying every camera (moving, or static: :func:`static_rig_prior`); refuses
    cameras on several bodies or on a body the config does not define."""
    names = {c.rig_body for c in cams}
    if len(names) != 1:
        raise VisposeError(
            f"cameras sit on several bodies ({', '.join(sorted(names))})", hint="one camera rig is supported"
        )
    name = names.pop()
    known = [b.name for b in cfg.bodies]
    if name not in known:
        raise VisposeError(
            f"rig_body {name!r} is not a body of the config", path=cfg.source, hint="bodies: " + ", ".join(known)
        )
    return name


def static_rig_prior(prob: RigProblem, cfg: TagslamConfig, rig: str) -> PosePrior | None:
    """The prior on ``map_T_rig`` of a static rig body: its ``pose`` where the config gives one;
    else, where no seen static tag has a known map pose, the identity (tight: the map frame is the
    rig's); else None (the static tags place it)."""
    pose = cfg.body(rig).pose
    if pose is not None:
        return pose
    seen = {int(t) for o in prob.obs for t in o.tag}
    if seen & set(known_world_tags(prob)):
        return None
    return PosePrior(np.eye(4), np.full(3, _TIGHT), np.full(3, _TIGHT))


def static_default_dropped(cfg: TagslamConfig, rig: str) -> tuple[TagslamConfig, list[str]]:
    """Static cameras and a static ``default_body`` that lists no tags (TagSLAM test_24's ``lab``):
    the ids no body lists are dropped and counted, not mapped as static tags on it; the config
    without the default body and the summary's line saying so (else the config as it is)."""
    default = cfg.body(cfg.default_body) if cfg.default_body is not None else None
    if not cfg.body(rig).is_static or default is None or not default.is_static or default.tags:
        return cfg, []
    note = (
        f"default_body {default.name} is static and lists no tags: with static cameras the ids no body"
        " lists are dropped (counted), not mapped as static tags"
    )
    return replace(cfg, default_body=None), [note]


def hamming_limit(cfg: TagslamConfig, body: BodySpec | None) -> int:
    """The bit errors a detection of a tag on ``body`` may have (``max_hamming_distance``: the
    body's and the top-level one, the smaller; the top-level one for a tag no body owns)."""
    return cfg.max_hamming_global if body is None else min(body.max_hamming, cfg.max_hamming_global)


def _keep_mask(
    det: BagDetections, cfg: TagslamConfig, cams: list[RigCamera], rep: DropReport
) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    tags = det.tag.copy()
    if cfg.remaps:
        for i in range(len(det)):
            tags[i] = cfg.remap(int(tags[i]), cams[int(det.camera[i])].name, int(det.stamp_ns[i]))
    keep = np.ones(len(det), dtype=bool)
    for i in range(len(det)):
        t = int(tags[i])
        if cfg.squashed(int(det.tag[i]), cams[int(det.camera[i])].name, int(det.stamp_ns[i])):  # hook: the detected id
            rep.squashed += 1
            keep[i] = False
            continue
        body = cfg.body_of_tag(t)
        if body is None or cfg.tag_size(t) is None:
            if any(t in b.ignore_tags and (t in b.tags or b.name == cfg.default_body) for b in cfg.bodies):
                rep.ignored += 1
            else:
                rep.no_body += 1
                rep.unknown_ids.add(t)
            keep[i] = False
        elif det.hamming[i] > hamming_limit(cfg, body):
            rep.hamming += 1
            keep[i] = False
    key = np.column_stack([det.stamp_ns, det.camera, tags]).reshape(len(det), 3)  # no arithmetic: no overflow
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    dup = counts[inv.reshape(-1)] > 1
    rep.duplicate += int(np.sum(dup & keep))
    return keep & ~dup, tags


def build_rig_problem(
    det: BagDetections, cfg: TagslamConfig, cams: list[RigCamera], extrinsics: dict[str, Extrinsic]
) -> tuple[RigProblem, NDArray[np.int64], DropReport, list[str]]:
    """The problem (observation ``frame`` = index into the returned stamps), the stamps (ns),
    what was dropped, and the static body names (index = body id of the problem)."""
    rep = DropReport()
    keep, tags = _keep_mask(det, cfg, cams, rep)
    stamps = det.frames_ns
    index = np.searchsorted(stamps, det.stamp_ns)
    obs: list[Observations] = []
    for c, rc in enumerate(cams):
        sel = keep & (det.camera == c)
        size = np.array([cfg.tag_size(int(t)) for t in tags[sel]], dtype=np.float64)
        o, bad = make_observations(index[sel], tags[sel], size, det.corners_uv[sel], rc.camera)
        rep.bad_geometry += bad
        rep.kept += len(o)
        obs.append(o)
    statics = [b.name for b in cfg.bodies if b.is_static]
    tag_body: dict[int, tuple[int, PosePrior]] = {}
    body_prior: dict[int, PosePrior] = {}
    for k, name in enumerate(statics):
        b = cfg.body(name)
        if b.pose is not None:
            body_prior[k] = b.pose
        for t, spec in b.tags.items():
            if spec.body_T_tag is not None:
                tag_body[t] = (k, spec.body_T_tag)
    fixed: dict[int, F64] = {}
    free: dict[int, tuple[F64, F64] | None] = {}
    for c, rc in enumerate(cams):
        ex = extrinsics.get(rc.name)
        if ex is not None and float(np.max(ex.sigmas)) <= FIXED_SIGMA:
            fixed[c] = ex.rig_T_cam
        else:
            free[c] = None if ex is None else (ex.rig_T_cam, ex.sqrt_info)
    if not fixed:  # nothing defines the rig frame: it is the first camera's
        first = min(free)
        fixed[first] = extrinsics[cams[first].name].rig_T_cam if cams[first].name in extrinsics else np.eye(4)
        free.pop(first)
    moving = [b.name for b in cfg.bodies if not b.is_static and b.name != cams[0].rig_body]
    moving_tag: dict[int, tuple[int, PosePrior | None]] = {}
    for o in obs:
        for t in {int(t) for t in o.tag}:
            owner = cfg.body_of_tag(t)
            if owner is not None and owner.name in moving:
                listed = owner.tags.get(t)
                moving_tag[t] = (moving.index(owner.name), None if listed is None else listed.body_T_tag)
    prob = RigProblem(obs, [c.camera for c in cams], fixed, free, tag_body, body_prior, measurements=cfg.measurements)
    prob.moving, prob.moving_tag = moving, moving_tag
    rig = cams[0].rig_body
    if cfg.body(rig).is_static:  # static cameras: one rig pose for every stamp
        prob.static_rig, prob.static_rig_prior = True, static_rig_prior(prob, cfg, rig)
        k_rig = statics.index(rig)
        prob.static_rig_body = k_rig if any(k == k_rig for k, _ in tag_body.values()) else None
    else:  # tags on the moving rig itself (TagSLAM: a rig that carries tags), posed in its frame
        prob.rig_tag = _rig_tags(cfg, rig, obs)
    return prob, stamps, rep, statics


def _rig_tags(cfg: TagslamConfig, rig: str, obs: list[Observations]) -> dict[int, PosePrior | None]:
    """The tags seen that sit on the moving body carrying the cameras, each with its ``body_T_tag``
    prior (None where the config gives none): TagSLAM's tag projection uses that body's pose at the
    stamp for both the cameras and the tag, so they move with the rig."""
    body = cfg.body(rig)
    seen = {int(t) for o in obs for t in o.tag}
    out: dict[int, PosePrior | None] = {}
    for t in sorted(seen):
        owner = cfg.body_of_tag(t)
        if owner is not None and owner.name == rig:
            listed = body.tags.get(t)
            out[t] = None if listed is None else listed.body_T_tag
    return out


def known_world_tags(prob: RigProblem) -> dict[int, F64]:
    """``map_T_tag`` of every tag whose place follows from priors alone (body pose and tag pose)."""
    return {t: prob.body_prior[k].T @ pr.T for t, (k, pr) in prob.tag_body.items() if k in prob.body_prior}


__all__ = [
    "DropReport",
    "build_rig_problem",
    "hamming_limit",
    "known_world_tags",
    "rig_body_of",
    "static_default_dropped",
    "static_rig_prior",
]
