"""Building the one tag-SLAM graph (GTSAM) of a :class:`~vispose.tagslam.problem.RigProblem` at a
:class:`~vispose.tagslam.problem.RigState`: :func:`build_rig_graph`, in named steps (tags and
bodies, the rig's poses and odometry, extrinsics, projections, moving bodies). The variables and
factors are described in :mod:`vispose.tagslam.rig_graph`, which solves the graph.
"""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.tagslam.factors import (
    body_tie,
    inverse_prior_factor,
    measurement_factor,
    pose3,
    projection_factory,
    rig_tie,
    sqrt_info_noise,
)
from vispose.tagslam.odometry import linked_stamps
from vispose.tagslam.problem import (
    FIXED_SIGMA,
    NCAM,
    RigOptions,
    RigProblem,
    RigState,
    graph_symbols,
    moving_cam_key,
    moving_keys,
)
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.tagslam.tagslam_config import PosePrior
from vispose.transforms import invert_T

#: per factor ``(kind, camera, stamp, observation)``
Meta = list[tuple[str, int, int, int]]


def _add_tags(
    graph: Any, values: Any, prob: RigProblem, st: RigState, opt: RigOptions, live: set[int]
) -> dict[int, int]:
    """Tags, corners, bodies, priors and measurements into ``graph``; returns ``{factor index: tag}``
    of the tag priors."""
    import gtsam

    B, _, L, P, W, _, _ = graph_symbols()
    rigid = gtsam.noiseModel.Isotropic.Sigma(3, opt.corner_sigma_m)
    pinned = gtsam.noiseModel.Isotropic.Sigma(3, opt.corner_sigma_m * opt.pin_ratio)
    sizes = {int(t): float(s) for o in prob.obs for t, s in zip(o.tag, o.size)}
    bodies_used: set[int] = set()
    tag_priors: dict[int, int] = {}
    for t in sorted(live):
        moving = prob.frame_of(t) is not None  # on a moving body (the rig too): its body's frame
        T = st.body_T_tag[t] if moving else st.map_T_tag[t]
        values.insert(P(t), pose3(invert_T(T)))
        corners = tag_corners_tag(sizes[t])
        world = corners @ T[:3, :3].T + T[:3, 3]
        for k in range(4):
            values.insert(W(4 * t + k), world[k])
            values.insert(L(4 * t + k), corners[k])
            graph.add(gtsam.PriorFactorPoint3(L(4 * t + k), corners[k], pinned))
            graph.add(gtsam.ReferenceFrameFactorPoint3Pose3(W(4 * t + k), P(t), L(4 * t + k), rigid))
        mprior = prob.rig_tag[t] if t in prob.rig_tag else prob.moving_tag[t][1] if moving else None
        if mprior is not None:  # body_T_tag on its moving body: a prior on tag_T_body
            graph.add(inverse_prior_factor(P(t), mprior))
        if moving:
            continue
        if t in prob.tag_body and prob.tag_body[t][0] in st.map_T_body:
            k_body, prior = prob.tag_body[t]
            graph.add(body_tie(prior.T, prior.position_noise, prior.rotation_noise, P(t), B(k_body)))
            bodies_used.add(k_body)
        if t in prob.tag_prior:
            graph.add(inverse_prior_factor(P(t), prob.tag_prior[t]))
            tag_priors[graph.size() - 1] = t
    for m in prob.measurements:
        if all(t in live for t in m.tags) and len({prob.frame_of(t) for t in m.tags}) == 1:
            graph.add(measurement_factor(m, W))
    for k_body in sorted(bodies_used):
        values.insert(B(k_body), pose3(st.map_T_body[k_body]))
        if k_body in prob.body_prior:
            graph.add(_pose_prior(B(k_body), prob.body_prior[k_body]))
    return tag_priors


def _pose_prior(key: int, pr: PosePrior) -> Any:
    """A prior on the pose ``key`` (``map_T_body``) from a config's :class:`PosePrior`."""
    import gtsam

    noise = gtsam.noiseModel.Diagonal.Sigmas(np.concatenate([pr.rotation_noise, pr.position_noise]))
    return gtsam.PriorFactorPose3(key, pose3(pr.T), noise)


def _pixel_noise(opt: RigOptions) -> Any:
    """The corner factors' noise: ``pixel_noise``, robust (Huber) where ``huber_k`` is given."""
    import gtsam

    pix = gtsam.noiseModel.Isotropic.Sigma(2, opt.pixel_noise)
    if opt.huber_k is None:
        return pix
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(opt.huber_k), pix)


def _add_rig_poses(
    graph: Any, values: Any, meta: Meta, prob: RigProblem, st: RigState, stamps: list[int], opt: RigOptions
) -> None:
    """``x(s)`` of every stamp observed or linked by odometry, amnesia's rig priors, odometry links;
    a static rig's ties (:func:`_add_static_rig`)."""
    import gtsam

    X = graph_symbols()[5]
    odom = [(a, b, d, sg) for a, b, d, sg in prob.odometry if a in st.map_T_rig and b in st.map_T_rig]
    posed = sorted(set(stamps) | {s for a, b, _, _ in odom for s in (a, b)})
    for s in posed:
        values.insert(X(s), pose3(st.map_T_rig[s]))
    if prob.static_rig:
        _add_static_rig(graph, values, meta, prob, posed, opt.tie_sigma)
    for k, (T, R) in sorted(prob.rig_prior.items()):  # hook: amnesia's prior from the previous stamp
        if k in st.map_T_rig and values.exists(X(k)):
            graph.add(gtsam.PriorFactorPose3(X(k), pose3(T), sqrt_info_noise(R)))
            meta.append(("rig_prior", -1, k, -1))
    for a, b, d, sg in odom:
        graph.add(gtsam.BetweenFactorPose3(X(a), X(b), pose3(d), gtsam.noiseModel.Diagonal.Sigmas(sg)))
        meta.append(("odom", -1, a, -1))


def _add_static_rig(graph: Any, values: Any, meta: Meta, prob: RigProblem, posed: list[int], sigma: float) -> None:
    """Static cameras: the ``x(s)`` of consecutive posed stamps tied as one pose by an identity
    relative pose at ``sigma`` (``RigOptions.tie_sigma``: tighter, 10 µm or 3 µm, and GTSAM calls
    a static tag seen from the two cameras of the synthetic test indeterminate; at 0.1 mm its
    stamps' poses come out within 6 µm of one another), the rig body's prior on the first. Tags
    the cameras' body lists at a pose on it (``static_rig_body``): that body's ``B`` tied to the
    first ``x`` the same way (TagSLAM's one pose of the body), its prior then held by ``B`` alone."""
    import gtsam

    B, X = graph_symbols()[0], graph_symbols()[5]
    tie = gtsam.noiseModel.Isotropic.Sigma(6, sigma)
    for a, b in itertools.pairwise(posed):
        graph.add(gtsam.BetweenFactorPose3(X(a), X(b), gtsam.Pose3(), tie))
        meta.append(("static_rig", -1, a, -1))
    k = prob.static_rig_body
    tied = k is not None and bool(posed) and values.exists(B(k))
    if tied:
        graph.add(gtsam.BetweenFactorPose3(B(k), X(posed[0]), gtsam.Pose3(), tie))
        meta.append(("static_rig", -1, posed[0], -1))
    pr = prob.static_rig_prior
    if pr is not None and posed and not (tied and k in prob.body_prior):
        graph.add(_pose_prior(X(posed[0]), pr))
        meta.append(("static_rig_prior", -1, posed[0], -1))


def _add_extrinsics(graph: Any, values: Any, meta: Meta, prob: RigProblem, st: RigState) -> None:
    """``e(c)`` of every camera whose extrinsic is estimated, with its prior where it has one."""
    import gtsam

    E = graph_symbols()[1]
    for c, rig_T_cam in st.rig_T_cam.items():
        if c in prob.free:
            values.insert(E(c), pose3(rig_T_cam))
            prior = prob.free[c]
            if prior is not None:
                graph.add(gtsam.PriorFactorPose3(E(c), pose3(prior[0]), sqrt_info_noise(prior[1])))
                meta.append(("extrinsic", c, 0, -1))


def _add_projections(
    graph: Any,
    values: Any,
    meta: Meta,
    prob: RigProblem,
    st: RigState,
    use: list[NDArray[np.bool_]],
    opt: RigOptions,
    live_tags: set[int],
    corner_use: list[NDArray[np.bool_]] | None,
) -> tuple[set[tuple[int, int]], set[tuple[int, int, int]]]:
    """The corner factors of every used observation (and the ``y = x e`` ties of cameras whose
    extrinsic is estimated); returns the ``(moving body, stamp)`` seen and the
    ``(moving body, stamp, camera)`` whose ``body_T_cam`` is a variable."""
    _, E, _, _, W, X, Y = graph_symbols()
    noise = _pixel_noise(opt)
    moving_seen: set[tuple[int, int]] = set()
    moving_cams: set[tuple[int, int, int]] = set()
    on_rig: set[int] = set()  # cameras seeing a tag on the rig
    for c, o in enumerate(prob.obs):
        if c not in st.rig_T_cam:
            continue
        bps = None if c in prob.free else pose3(prob.fixed[c])
        make = projection_factory(prob.cameras[c], noise, bps)
        make_rig = projection_factory(prob.cameras[c], noise) if prob.rig_tag else make
        cam_stamps: set[int] = set()
        for i in np.flatnonzero(use[c]):
            s, t = int(o.frame[i]), int(o.tag[i])
            if s not in st.map_T_rig or t not in live_tags:
                continue
            k_mov = prob.moving_of(t)
            if t in prob.rig_tag:  # a tag on the rig: seen from the camera at its rig_T_cam, e(c)
                pose_key = E(c)
                on_rig.add(c)
            elif k_mov is not None:
                if (k_mov, s) not in st.map_T_moving:
                    continue
                moving_seen.add((k_mov, s))
                if bps is not None:
                    pose_key = moving_keys(k_mov, s)[1]
                else:
                    pose_key = moving_cam_key(k_mov, s, c)
                    moving_cams.add((k_mov, s, c))
            else:
                pose_key = X(s) if bps is not None else Y(NCAM * s + c)
                cam_stamps.add(s)
            mk = make_rig if t in prob.rig_tag else make
            for k in range(4):
                if corner_use is None or corner_use[c][i, k]:
                    graph.add(mk(o.corners_uv[i, k], pose_key, W(4 * t + k)))
                    meta.append(("proj", c, s, int(i)))
        if c in prob.free:
            for s in sorted(cam_stamps):
                values.insert(Y(NCAM * s + c), pose3(st.map_T_rig[s] @ st.rig_T_cam[c]))
                graph.add(rig_tie(opt.tie_sigma, X(s), E(c), Y(NCAM * s + c)))
                meta.append(("tie", c, s, -1))
    _fixed_on_rig(graph, values, meta, prob, on_rig)
    return moving_seen, moving_cams


def _fixed_on_rig(graph: Any, values: Any, meta: Meta, prob: RigProblem, cams: set[int]) -> None:
    """A camera of constant ``rig_T_cam`` that sees a tag on the rig: its ``e(c)`` too, held
    there by a prior at a tenth of :data:`~vispose.tagslam.problem.FIXED_SIGMA`."""
    import gtsam

    E = graph_symbols()[1]
    noise = gtsam.noiseModel.Isotropic.Sigma(6, FIXED_SIGMA / 10)
    for c in sorted(c for c in cams if c in prob.fixed):
        values.insert(E(c), pose3(prob.fixed[c]))
        graph.add(gtsam.PriorFactorPose3(E(c), pose3(prob.fixed[c]), noise))
        meta.append(("extrinsic", c, 0, -1))


def _add_moving_bodies(
    graph: Any,
    values: Any,
    meta: Meta,
    prob: RigProblem,
    st: RigState,
    opt: RigOptions,
    moving_seen: set[tuple[int, int]],
    moving_cams: set[tuple[int, int, int]],
) -> None:
    """Per moving body and stamp seen: ``d``, ``r`` tied by ``x = d r``; its odometry links
    (:func:`_add_moving_links`); the ``v = r e(c)`` ties of cameras with an estimated extrinsic."""
    X = graph_symbols()[5]
    E = graph_symbols()[1]
    for k, s in sorted(moving_seen):  # x(s) = d r: the rig at s seen from moving body k
        dk, rk = moving_keys(k, s)
        map_T_body = st.map_T_moving[(k, s)]
        values.insert(dk, pose3(map_T_body))
        values.insert(rk, pose3(invert_T(map_T_body) @ st.map_T_rig[s]))
        graph.add(rig_tie(opt.tie_sigma, dk, rk, X(s)))
        meta.append(("moving_tie", -1, s, k))
    _add_moving_links(graph, values, meta, prob, st, moving_seen)
    for k, s, c in sorted(moving_cams):  # v = r e(c): a camera with an estimated extrinsic
        rk, zk = moving_keys(k, s)[1], moving_cam_key(k, s, c)
        values.insert(zk, pose3(invert_T(st.map_T_moving[(k, s)]) @ st.map_T_rig[s] @ st.rig_T_cam[c]))
        graph.add(rig_tie(opt.tie_sigma, rk, E(c), zk))
        meta.append(("tie", c, s, -1))


def _add_moving_links(
    graph: Any, values: Any, meta: Meta, prob: RigProblem, st: RigState, moving_seen: set[tuple[int, int]]
) -> None:
    """A moving body's odometry (the bag's or fake): ``d`` at the stamps its links carry from one it
    is seen at (:func:`~vispose.tagslam.odometry.linked_stamps`; posed there only so), the links
    between them, and amnesia's priors on ``d`` (the previous stamp's pose carried)."""
    import gtsam

    for k, links in sorted(prob.moving_odometry.items()):
        seen = {s for kk, s in moving_seen if kk == k}
        known = {s for kk, s in st.map_T_moving if kk == k}
        posed = linked_stamps(seen, known, links)
        for s in sorted(posed - seen):
            values.insert(moving_keys(k, s)[0], pose3(st.map_T_moving[(k, s)]))
        for a, b, delta, sigmas in links:
            if a in posed and b in posed:
                noise = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
                graph.add(gtsam.BetweenFactorPose3(moving_keys(k, a)[0], moving_keys(k, b)[0], pose3(delta), noise))
                meta.append(("odom", -1, a, k))
    for (k, s), (T, R) in sorted(prob.moving_prior.items(), key=lambda e: e[0]):
        if values.exists(moving_keys(k, s)[0]):
            graph.add(gtsam.PriorFactorPose3(moving_keys(k, s)[0], pose3(T), sqrt_info_noise(R)))
            meta.append(("moving_prior", -1, s, k))


def build_rig_graph(
    prob: RigProblem,
    st: RigState,
    use: list[NDArray[np.bool_]],
    opt: RigOptions,
    corner_use: list[NDArray[np.bool_]] | None = None,
) -> tuple[Any, Any, Meta]:
    """The graph, its initial values and, per factor, ``(kind, camera, stamp, observation)``
    (a tag prior: ``("tag_prior", -1, 0, tag)``); ``corner_use`` (per camera ``(M_c, 4)``) leaves
    out single corners."""
    import gtsam

    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    live_tags = {int(t) for o, u in zip(prob.obs, use) for t in o.tag[u]} & (set(st.map_T_tag) | set(st.body_T_tag))
    tag_priors = _add_tags(graph, values, prob, st, opt, live_tags)
    meta: Meta = [("setup", -1, 0, -1)] * graph.size()
    for j, t in tag_priors.items():
        meta[j] = ("tag_prior", -1, 0, t)
    stamps = sorted({int(f) for o, u in zip(prob.obs, use) for f in o.frame[u]} & set(st.map_T_rig))
    _add_rig_poses(graph, values, meta, prob, st, stamps, opt)
    _add_extrinsics(graph, values, meta, prob, st)
    moving_seen, moving_cams = _add_projections(graph, values, meta, prob, st, use, opt, live_tags, corner_use)
    _add_moving_bodies(graph, values, meta, prob, st, opt, moving_seen, moving_cams)
    return graph, values, meta


__all__ = ["Meta", "build_rig_graph"]
