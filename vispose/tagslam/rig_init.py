"""Initial values for a rig problem: per-camera initialisation (:mod:`vispose.tagslam.init`),
then rig poses from the cameras with known extrinsics and estimated extrinsics for the others.

Cameras with a constant extrinsic go first; each camera's initialisation starts from every tag
mapped so far (and the whole board of any board one of whose tags is mapped), so a second camera
sees the first one's map. Tags that no chain of shared tags connects to the map (cameras of a rig
that never see a tag with a known pose, nor one the others see) are mapped in a frame of their
own and that frame is placed through the rig: the robust mean, over the stamps posed in both, of
``map_T_rig @ local_T_rig^-1`` (:func:`_join_components`). Rig poses come from the cameras whose
extrinsic is known (constant, or its prior from camera_poses.yaml), the camera with most tags at
each stamp; ``rig_T_cam`` of a camera without a prior is the robust mean (:func:`_robust_mean_T`:
flipped IPPE frames do not drag it) of ``map_T_rig^-1 map_T_cam`` over the stamps both are posed.
Last, each stamp that several cameras pose takes the rig pose, among theirs, that all of that
stamp's observations fit best (:func:`_rig_consistent`).

Tags on other moving bodies are left out of all that; each such body is then initialised on its
own (:func:`init_moving_bodies`): per camera, the same initialisation on its observations of the body's
tags with the tags of known ``body_T_tag`` as the known ones gives ``body_T_cam`` per stamp (and
the body's other tags in its frame), so ``map_T_body = map_T_rig rig_T_cam body_T_cam^-1``, from
the camera seeing most of its tags at that stamp. An estimated camera that sees no static tag
(static cameras watching moving bodies, or a camera of a moving rig that sees only a moving body)
is placed through the moving bodies the other cameras pose at the same stamps, in a chain
(:func:`_through_moving`).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.tagslam.geometry import corner_rms, ippe_solutions
from vispose.tagslam.init import InitOptions, initialize
from vispose.tagslam.odometry import chain_poses
from vispose.tagslam.rig_graph import RigProblem, RigState, initial_bodies
from vispose.transforms import invert_T, make_T, orthonormalize, rotation_angle
from vispose.typing import F64


def _with_boards(prob: RigProblem, map_T_tag: dict[int, F64]) -> dict[int, F64]:
    bodies = initial_bodies(prob, map_T_tag)
    out = dict(map_T_tag)
    for t, (k, prior) in prob.tag_body.items():
        if t not in out and k in bodies:
            out[t] = bodies[k] @ prior.T
    return out


def _init_cameras(
    prob: RigProblem, map_T_tag: dict[int, F64], opt: InitOptions, cameras: list[int] | None = None
) -> tuple[dict[int, F64], dict[int, dict[int, F64]], dict[int, dict[int, int]], dict[int, set[int]]]:
    """Per-camera initialisation, twice (an early camera then uses tags a later one mapped);
    returns the map, per camera its frames' poses, their tag counts and its reliable frames."""
    order = [c for c in sorted(prob.fixed) + sorted(prob.free) if cameras is None or c in cameras]
    cam_poses: dict[int, dict[int, F64]] = {}
    n_tags: dict[int, dict[int, int]] = {}
    reliable: dict[int, set[int]] = {}
    for _ in range(2):
        before = len(map_T_tag)
        for c in order:
            o = prob.obs[c]
            if len(o) == 0:
                continue
            res = initialize(o, map_T_tag, prob.cameras[c], opt)
            map_T_tag = _with_boards(prob, {**res.world_T_tag, **map_T_tag})
            cam_poses[c] = res.world_T_cam
            n_tags[c] = {f: fi.n_tags for f, fi in res.frames.items()}
            reliable[c] = {f for f, fi in res.frames.items() if not fi.ambiguous or fi.resolved_by_time}
        if len(map_T_tag) == before:
            break
    return map_T_tag, cam_poses, n_tags, reliable


def _rig_poses(
    prob: RigProblem, cam_poses: dict[int, dict[int, F64]], n_tags: dict[int, dict[int, int]]
) -> tuple[dict[int, F64], dict[int, F64]]:
    rig_T_cam = dict(prob.fixed)
    rig_T_cam.update({c: prior[0] for c, prior in prob.free.items() if prior is not None})
    map_T_rig: dict[int, F64] = {}
    best: dict[int, tuple[bool, int]] = {}
    for c in sorted(rig_T_cam):  # cameras whose extrinsic is known or has a prior
        for s, T in cam_poses.get(c, {}).items():
            rank = (c in prob.fixed, n_tags[c][s])
            if rank > best.get(s, (False, 0)):
                map_T_rig[s], best[s] = T @ invert_T(rig_T_cam[c]), rank
    for c in sorted(c for c in prob.free if c not in rig_T_cam):
        poses = cam_poses.get(c, {})
        pairs = [invert_T(map_T_rig[s]) @ T for s, T in poses.items() if s in map_T_rig]
        if pairs:
            rig_T_cam[c] = _robust_mean_T(np.stack(pairs))
    for c in sorted(rig_T_cam):
        for s, T in cam_poses.get(c, {}).items():
            if s not in map_T_rig:
                map_T_rig[s] = T @ invert_T(rig_T_cam[c])
    return map_T_rig, rig_T_cam


def _rig_consistent(
    prob: RigProblem,
    map_T_rig: dict[int, F64],
    rig_T_cam: dict[int, F64],
    cam_poses: dict[int, dict[int, F64]],
    map_T_tag: dict[int, F64],
    cap_px: float,
) -> dict[int, F64]:
    """Per stamp seen by several cameras, the rig pose among theirs (``map_T_cam rig_T_cam^-1``)
    that best fits every camera's observations of mapped tags at that stamp (mean capped corner
    RMS): one camera's flipped or far single-tag pose is outvoted by the others (test_8: 14 stamps
    0.3-4 m off from the first camera alone)."""
    by: dict[tuple[int, int], list[int]] = {}
    for c, o in enumerate(prob.obs):
        if c in rig_T_cam:
            for i in np.flatnonzero(np.isin(o.tag, np.fromiter(map_T_tag, dtype=np.int64))):
                by.setdefault((c, int(o.frame[i])), []).append(int(i))
    out = dict(map_T_rig)
    for s in map_T_rig:
        cands = [poses[s] @ invert_T(rig_T_cam[c]) for c, poses in cam_poses.items() if c in rig_T_cam and s in poses]
        if len(cands) < 2:
            continue
        C = np.stack([map_T_rig[s], *cands])
        cost, n = np.zeros(len(C)), 0
        for c in rig_T_cam:
            idx = np.asarray(by.get((c, s), []), dtype=np.int64)
            if idx.size == 0:
                continue
            o = prob.obs[c]
            W = np.stack([map_T_tag[int(t)] for t in o.tag[idx]])
            cam_T_tag = invert_T(C @ rig_T_cam[c])[:, None] @ W[None]
            rms = corner_rms(prob.cameras[c], cam_T_tag, o.size[idx][None], o.corners_uv[idx][None])
            cost, n = cost + np.minimum(rms, cap_px).sum(axis=1), n + idx.size
        if n:
            out[s] = C[int(np.argmin(cost))]
    return out


def _robust_mean_T(Ts: F64, iterations: int = 20) -> F64:
    """A pose mean that outliers (a flipped IPPE frame, a bad detection) cannot drag: the geometric
    median of the rotation matrices (Weiszfeld, projected onto SO(3)) and of the translations,
    then the plain mean of the poses within 3 robust deviations of it."""
    R, t = Ts[:, :3, :3].reshape(-1, 9), Ts[:, :3, 3]
    m_R, m_t = np.median(R, axis=0), np.median(t, axis=0)
    for _ in range(iterations):
        m_R = _weiszfeld_step(R, m_R)
        m_t = _weiszfeld_step(t, m_t)
    center = make_T(orthonormalize(m_R.reshape(3, 3)), m_t)
    ang = rotation_angle(Ts[:, :3, :3], center[None, :3, :3])
    dist = np.linalg.norm(t - m_t, axis=1)
    keep = (ang <= max(3.0 * 1.4826 * float(np.median(ang)), 1e-3)) & (
        dist <= max(3.0 * 1.4826 * float(np.median(dist)), 1e-3)
    )
    if not np.any(keep):
        return center
    return make_T(orthonormalize(R[keep].mean(axis=0).reshape(3, 3)), t[keep].mean(axis=0))


def _weiszfeld_step(x: F64, m: F64) -> F64:
    w = 1.0 / np.maximum(np.linalg.norm(x - m, axis=1), 1e-9)
    return np.asarray((w[:, None] * x).sum(axis=0) / w.sum())


def _local_rig(
    rig_T_cam: dict[int, F64],
    cam_poses: dict[int, dict[int, F64]],
    n_tags: dict[int, dict[int, int]],
    reliable: dict[int, set[int]],
) -> dict[int, F64]:
    """``X_T_rig`` per stamp from the given cameras' poses in some frame X (reliable frames with
    most tags first; a constant or prior extrinsic takes the camera to the rig)."""
    out: dict[int, F64] = {}
    best: dict[int, tuple[bool, int]] = {}
    for c in sorted(cam_poses):
        if c not in rig_T_cam:
            continue
        for s, T in cam_poses[c].items():
            rank = (s in reliable.get(c, set()), n_tags[c][s])
            if rank > best.get(s, (False, 0)):
                out[s], best[s] = T @ invert_T(rig_T_cam[c]), rank
    return out


def _join_components(
    prob: RigProblem,
    map_T_tag: dict[int, F64],
    cam_poses: dict[int, dict[int, F64]],
    n_tags: dict[int, dict[int, int]],
    reliable: dict[int, set[int]],
    opt: InitOptions,
) -> dict[int, F64]:
    """Tags no chain of shared tags connects to the map (e.g. cameras of a rig that never see a tag
    with a known pose, nor a tag another camera sees) are mapped in a frame of their own, anchored
    on their most-seen tag, and that frame is put into the map through the rig: at every stamp
    posed in both, the cameras' known extrinsics give ``map_T_rig`` and ``local_T_rig``, and the
    robust mean of ``map_T_rig @ local_T_rig^-1`` over those stamps places the whole local map
    (camera poses included). Repeated while a component joins; updates the dicts in place."""
    rig_T_cam = dict(prob.fixed)
    rig_T_cam.update({c: prior[0] for c, prior in prob.free.items() if prior is not None})
    tried: set[int] = set()
    while True:
        seen = np.concatenate([o.tag for o in prob.obs]) if prob.obs else np.zeros(0, dtype=np.int64)
        left = seen[~np.isin(seen, np.fromiter(map_T_tag, dtype=np.int64)) & ~np.isin(seen, list(tried))]
        if left.size == 0:
            return map_T_tag
        ids, counts = np.unique(left, return_counts=True)
        anchor = int(ids[np.argmax(counts)])
        tried.add(anchor)
        cams = [c for c, o in enumerate(prob.obs) if np.isin(o.tag, left).any()]
        local = _with_boards(prob, {anchor: np.eye(4)})
        local_tags, local_poses, local_n, local_rel = _init_cameras(prob, local, opt, cams)
        local_tags = {t: T for t, T in local_tags.items() if t not in map_T_tag}
        tried.update(local_tags)  # the whole component: joined now or not at all
        map_rig = _local_rig(rig_T_cam, cam_poses, n_tags, reliable)
        loc_rig = _local_rig(rig_T_cam, local_poses, local_n, local_rel)
        both = sorted(set(map_rig) & set(loc_rig))
        if not both or len(local_tags) == 0:
            continue  # no stamp posed in both (or no camera with a known extrinsic sees it)
        pairs = np.stack([map_rig[s] @ invert_T(loc_rig[s]) for s in both])
        map_T_local = _robust_mean_T(pairs)
        for t, T in local_tags.items():
            map_T_tag[t] = map_T_local @ T
        for c, poses in local_poses.items():
            mine = cam_poses.setdefault(c, {})
            for s, T in poses.items():
                if s not in mine:
                    mine[s] = map_T_local @ T
                    n_tags.setdefault(c, {})[s] = local_n[c][s]
                    if s in local_rel[c]:
                        reliable.setdefault(c, set()).add(s)


def init_moving_bodies(
    prob: RigProblem, map_T_rig: dict[int, F64], rig_T_cam: dict[int, F64], opt: InitOptions
) -> tuple[dict[int, F64], dict[tuple[int, int], F64]]:
    """``body_T_tag`` of the moving bodies' tags and ``map_T_body`` per (body, stamp) (module docstring)."""
    body_T_tag: dict[int, F64] = {}
    map_T_moving: dict[tuple[int, int], F64] = {}
    for k, name in enumerate(prob.moving):
        tags = np.array(prob.moving_tags(k), dtype=np.int64)
        known = {int(t): pr.T for t in tags if (pr := prob.moving_tag[int(t)][1]) is not None}
        seen = any(np.isin(o.tag, tags).any() for o in prob.obs)
        if seen and not known:
            raise VisposeError(
                f"moving body {name!r}: none of its tags has a pose on it, so its frame is undefined",
                hint="give one of its tags a pose (or make it a board)",
            )
        best: dict[int, tuple[int, F64]] = {}
        for c, o in enumerate(prob.obs):
            sub = o.subset(np.isin(o.tag, tags))
            if c not in rig_T_cam or len(sub) == 0:
                continue
            res = initialize(sub, {**body_T_tag, **known}, prob.cameras[c], opt)
            body_T_tag.update({t: T for t, T in res.world_T_tag.items() if t not in body_T_tag})
            for s, fi in res.frames.items():
                if s in map_T_rig and fi.n_tags > best.get(s, (0, None))[0]:
                    best[s] = (fi.n_tags, map_T_rig[s] @ rig_T_cam[c] @ invert_T(fi.world_T_cam))
        map_T_moving.update({(k, s): T for s, (_, T) in best.items()})
    return body_T_tag, map_T_moving


def moving_extrinsics(
    prob: RigProblem,
    map_T_rig: dict[int, F64],
    rig_T_cam: dict[int, F64],
    body_T_tag: dict[int, F64],
    map_T_moving: dict[tuple[int, int], F64],
    opt: InitOptions,
) -> dict[int, F64]:
    """``rig_T_cam`` of the estimated cameras still without one (they see no static tag, e.g.
    static cameras watching moving bodies only, a camera of a moving rig that sees only a moving
    body): the robust mean, over the (body, stamp) posed by
    the other cameras, of ``map_T_rig^-1 map_T_body body_T_cam``, ``body_T_cam`` from the camera's
    own view of the body's tags. Returns ``rig_T_cam`` with them added."""
    out = dict(rig_T_cam)
    for c in sorted(c for c in prob.free if c not in rig_T_cam):
        pairs = []
        for k in range(len(prob.moving)):
            tags = np.array(prob.moving_tags(k), dtype=np.int64)
            sub = prob.obs[c].subset(np.isin(prob.obs[c].tag, tags))
            known = {int(t): body_T_tag[int(t)] for t in tags if int(t) in body_T_tag}
            if len(sub) == 0 or not known:
                continue
            res = initialize(sub, known, prob.cameras[c], opt)
            pairs += [
                invert_T(map_T_rig[s]) @ map_T_moving[(k, s)] @ fi.world_T_cam
                for s, fi in res.frames.items()
                if (k, s) in map_T_moving and s in map_T_rig
            ]
        if pairs:
            out[c] = _robust_mean_T(np.stack(pairs))
    return out


def _static_view(prob: RigProblem) -> RigProblem:
    """The problem without the observations of moving bodies' tags and of the rig's own (the rig's
    own initialisation)."""
    if not prob.moving_tag and not prob.rig_tag:
        return prob
    ids = np.fromiter([*prob.moving_tag, *prob.rig_tag], dtype=np.int64)
    return replace(prob, obs=[o.subset(~np.isin(o.tag, ids)) for o in prob.obs])


def _static_rig_state(full: RigProblem, prob: RigProblem, known: dict[int, F64], opt: InitOptions) -> RigState:
    """Static cameras (``RigProblem.static_rig``): one ``map_T_rig`` for every stamp with a tag.
    The static tags are initialised as for a moving rig (from the known ones, else from the
    most-seen one at the origin of a local frame); the rig's pose is the robust mean of its
    per-stamp poses, placed by the rig body's prior where the static tags give no map frame (that
    frame then brought into the map through it: ``map_T_local = map_T_rig local_T_rig^-1``)."""
    pr = full.static_rig_prior
    map_T_C = pr.T if pr is not None else np.eye(4)
    rig_T_cam = dict(prob.fixed)
    rig_T_cam.update({c: p[0] for c, p in prob.free.items() if p is not None})
    map_T_tag: dict[int, F64] = dict(known)
    seen = np.concatenate([o.tag for o in prob.obs]) if prob.obs else np.zeros(0, dtype=np.int64)
    if seen.size:
        ids, counts = np.unique(seen, return_counts=True)
        seed = dict(known) if known else {int(ids[np.argmax(counts)]): np.eye(4)}
        tags, cam_poses, n_tags, reliable = _init_cameras(prob, _with_boards(prob, seed), opt)
        tags = _with_boards(prob, _join_components(prob, tags, cam_poses, n_tags, reliable, opt))
        local_T_rig, rig_T_cam = _rig_poses(prob, cam_poses, n_tags)
        local_T_rig = _rig_consistent(prob, local_T_rig, rig_T_cam, cam_poses, tags, opt.cap_px)
        if local_T_rig:
            local_T_C = _robust_mean_T(np.stack(list(local_T_rig.values())))
            if known:  # the static tags' frame is the map's
                map_T_C = local_T_C
            map_T_local = map_T_C @ invert_T(local_T_C)
            map_T_tag = {t: T if known else map_T_local @ T for t, T in tags.items()}
    rig_T_cam = _on_static_rig(prob, map_T_C, map_T_tag, rig_T_cam, opt)
    stamps = sorted({int(f) for o in full.obs for f in o.frame})
    map_T_rig = {s: map_T_C for s in stamps}
    rig_T_cam, body_T_tag, map_T_moving = _through_moving(full, map_T_rig, rig_T_cam, opt)
    return RigState(map_T_rig, map_T_tag, initial_bodies(prob, map_T_tag), rig_T_cam, body_T_tag, map_T_moving)


def _on_static_rig(
    prob: RigProblem, map_T_C: F64, map_T_tag: dict[int, F64], rig_T_cam: dict[int, F64], opt: InitOptions
) -> dict[int, F64]:
    """Static cameras whose body lists tags at a pose on it (``static_rig_body``: a tag on the
    camera mount): those tags mapped at ``map_T_C body_T_tag`` (into ``map_T_tag``), and an
    estimated camera still without ``rig_T_cam`` that sees them placed by them: the robust mean of
    ``map_T_C^-1 map_T_cam`` over its frames. Returns ``rig_T_cam`` with them added."""
    k = prob.static_rig_body
    if k is None:
        return rig_T_cam
    for t, (kk, prior) in prob.tag_body.items():
        if kk == k:
            map_T_tag.setdefault(t, map_T_C @ prior.T)
    out = dict(rig_T_cam)
    for c in sorted(c for c in prob.free if c not in out and len(prob.obs[c])):
        res = initialize(prob.obs[c], map_T_tag, prob.cameras[c], opt)
        poses = [invert_T(map_T_C) @ fi.world_T_cam for fi in res.frames.values()]
        if poses:
            out[c] = _robust_mean_T(np.stack(poses))
    return out


def _tag_in_camera(prob: RigProblem, c: int, idx: NDArray[np.int64]) -> F64:
    """``cam_T_tag`` of a tag fixed in camera ``c``'s frame (on the rig): the IPPE solution of
    one of its observations ``idx`` that fits all of them best (capped corner RMS)."""
    o = prob.obs[c]
    cands = [T for i in idx for T in ippe_solutions(o.xy_norm[i], float(o.size[i]))]
    if not cands:
        return np.full((4, 4), np.nan)
    C = np.stack(cands)
    rms = corner_rms(prob.cameras[c], C[:, None], o.size[idx][None], o.corners_uv[idx][None])
    return np.asarray(C[int(np.argmin(np.minimum(rms, 50.0).sum(axis=1)))])


def _init_rig_tags(prob: RigProblem, rig_T_cam: dict[int, F64]) -> tuple[dict[int, F64], dict[int, F64]]:
    """Tags on the moving rig itself (``rig_tag``): ``body_T_tag`` from their prior, else from a
    camera with an extrinsic (``rig_T_cam cam_T_tag``, :func:`_tag_in_camera`); an estimated camera
    still without ``rig_T_cam`` that sees such a tag of known ``body_T_tag`` placed by it (robust
    mean over its tags of ``body_T_tag cam_T_tag^-1``). Returns ``body_T_tag`` and ``rig_T_cam``."""
    body_T_tag = {t: pr.T for t, pr in prob.rig_tag.items() if pr is not None}
    out = dict(rig_T_cam)
    for c in [c for c in sorted(prob.fixed) + sorted(prob.free) if c in out]:
        o = prob.obs[c]
        for t in sorted(set(prob.rig_tag) - set(body_T_tag)):
            idx = np.flatnonzero(o.tag == t)
            if idx.size and np.isfinite(T := _tag_in_camera(prob, c, idx)).all():
                body_T_tag[t] = out[c] @ T
    for c in sorted(c for c in prob.free if c not in out):
        o = prob.obs[c]
        poses = [
            body_T_tag[t] @ invert_T(T)
            for t in sorted(set(body_T_tag) & {int(x) for x in o.tag})
            if np.isfinite(T := _tag_in_camera(prob, c, np.flatnonzero(o.tag == t))).all()
        ]
        if poses:
            out[c] = _robust_mean_T(np.stack(poses))
    return body_T_tag, out


def _through_moving(
    prob: RigProblem, map_T_rig: dict[int, F64], rig_T_cam: dict[int, F64], opt: InitOptions
) -> tuple[dict[int, F64], dict[int, F64], dict[tuple[int, int], F64]]:
    """The moving bodies (:func:`init_moving_bodies`) and the estimated cameras that see no static
    tag placed through them (:func:`moving_extrinsics`), repeated while a camera is placed: one
    placed so poses the bodies at more stamps, through which the next is placed (a chain). One
    path for static cameras and a moving rig. Returns ``rig_T_cam``, ``body_T_tag`` and
    ``map_T_moving``."""
    body_T_tag, map_T_moving = init_moving_bodies(prob, map_T_rig, rig_T_cam, opt)
    while True:
        more = moving_extrinsics(prob, map_T_rig, rig_T_cam, body_T_tag, map_T_moving, opt)
        if len(more) == len(rig_T_cam):
            return rig_T_cam, body_T_tag, map_T_moving
        rig_T_cam = more
        body_T_tag, map_T_moving = init_moving_bodies(prob, map_T_rig, rig_T_cam, opt)


def initial_state(prob: RigProblem, known: dict[int, F64], options: InitOptions | None = None) -> RigState:
    """Initial ``map_T_rig`` per stamp, ``map_T_tag``, ``map_T_body``, every ``rig_T_cam`` and
    the other moving bodies' poses and tags (static cameras: :func:`_static_rig_state`)."""
    opt = options or InitOptions()
    full, prob = prob, _static_view(prob)
    if full.static_rig:
        return _static_rig_state(full, prob, known, opt)
    map_T_tag, cam_poses, n_tags, reliable = _init_cameras(prob, _with_boards(prob, dict(known)), opt)
    map_T_tag = _with_boards(prob, _join_components(prob, map_T_tag, cam_poses, n_tags, reliable, opt))
    map_T_rig, rig_T_cam = _rig_poses(prob, cam_poses, n_tags)
    map_T_rig = _rig_consistent(prob, map_T_rig, rig_T_cam, cam_poses, map_T_tag, opt.cap_px)
    map_T_rig = chain_poses(map_T_rig, prob.odometry)  # stamps without a tag, through odometry
    rig_tags, rig_T_cam = _init_rig_tags(full, rig_T_cam)
    rig_T_cam, body_T_tag, map_T_moving = _through_moving(full, map_T_rig, rig_T_cam, opt)
    body_T_tag.update(rig_tags)
    return RigState(map_T_rig, map_T_tag, initial_bodies(prob, map_T_tag), rig_T_cam, body_T_tag, map_T_moving)


__all__ = ["init_moving_bodies", "initial_state", "moving_extrinsics"]
