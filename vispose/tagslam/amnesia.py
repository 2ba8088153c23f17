"""TagSLAM's ``amnesia: true``: every stamp solved on its own, from the config's priors.

What TagSLAM does (``TagSLAM::processTagsAndOdom`` -> ``copyPosesAndReset``): before each new
message set it throws the graph away and starts again from a copy of the *initial* graph (the
config's bodies, tags and their priors, the camera_poses.yaml priors, the measurements); the
only thing carried over is each moving body's pose at the previous stamp, bolted down by an
absolute prior of 0.001 (m, rad), which the fake odometry (``fake_odom_*_noise``) then ties to
the current stamp. Tag poses estimated from earlier frames, extrinsics refined by them and
tags discovered in them are forgotten.

Here (:func:`solve_amnesic`): for each stamp with observations, in time order, the rig problem
restricted to that stamp's observations, with every prior of the full problem and no odometry,
solved by :func:`~vispose.tagslam.rig_graph.solve_rig`; where the moving body has fake
odometry, the previous stamp's solved pose is a prior on this stamp's pose with covariance
``0.001^2 + fake^2`` per direction (the bolted pose composed with the identity motion;
:func:`~vispose.tagslam.fake_odom.motion_covariance` where the moving body is the watched one).
Stamps whose own solve fails are left without a pose and listed as unconstrained.

The result merges the per-stamp solves: each stamp's pose, covariance and observations' use and
residuals from its own solve; tags, bodies and extrinsics as the last stamp that solved them left
them (TagSLAM writes its last graph's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from vispose.tagslam.fake_odom import fake_odom_links, motion_covariance
from vispose.tagslam.frame_filters import FrameDrops, frames_above, not_at_stamps, observation_errors, without_frames
from vispose.tagslam.odometry import chain_poses
from vispose.tagslam.rig_graph import RigOptions, RigProblem, RigResult, RigState, solve_rig
from vispose.tagslam.tagslam_config import PosePrior, TagslamConfig
from vispose.typing import F64

#: TagSLAM's copyPosesAndReset: the previous pose's prior sigma (m and rad)
CARRIED_SIGMA = 1e-3
#: a one-stamp solve's corner ties (m; pinned as tightly): one view of a small tag whose prior is
#: loose (test_15's cube: 1 m, 1 rad) holds its out-of-plane rotation so weakly that the batch
#: solve's 1e-5 m ties (pinned at 1e-7 m) leave a system too ill-conditioned for Cholesky, and the
#: tag would be dropped as indeterminate; 0.1 mm is still a fifth of a pixel at 1.5 m and f 3300 px
STAMP_CORNER_SIGMA = 1e-4


@dataclass(frozen=True)
class MotionPrior:
    """The moving body's fake odometry ``(rotation rad, translation m)``; ``watched``: the moving
    body is the watched one (the problem's rig is the camera body seen from it)."""

    noise: tuple[float, float]
    watched: bool = False


def stamp_problem(prob: RigProblem, stamp: int) -> tuple[RigProblem, list[NDArray[np.int64]]]:
    """The problem with only ``stamp``'s observations (all priors kept, no odometry, no rig
    prior) and, per camera, the indices of those observations in ``prob``."""
    idx = [np.flatnonzero(o.frame == stamp) for o in prob.obs]
    obs = [o.subset(o.frame == stamp) for o in prob.obs]
    return replace(prob, obs=obs, odometry=[], rig_prior={}), idx


def carried_prior(prev_T: F64, motion: MotionPrior) -> tuple[F64, F64]:
    """The previous stamp's pose as a prior on the current one: ``(map_T_rig, sqrt-information)``."""
    return _sqrt_info(prev_T, motion_covariance(motion.noise, motion.watched, prev_T))


def odometry_prior(prev_T: F64, delta: F64, sigmas: F64) -> tuple[F64, F64]:
    """The previous stamp's pose moved by the bag's odometry ``delta`` (its link's ``sigmas``,
    rotation first): TagSLAM's bolted pose and odometry factor, as a prior on the current pose."""
    return _sqrt_info(prev_T @ delta, np.diag(np.asarray(sigmas, dtype=np.float64) ** 2))


def _sqrt_info(T: F64, motion_cov: F64) -> tuple[F64, F64]:
    cov = motion_cov + np.eye(6) * CARRIED_SIGMA**2
    info = np.linalg.inv(cov)
    info = 0.5 * (info + info.T)
    sqrt_info: F64 = np.asarray(np.linalg.cholesky(info).T, dtype=np.float64)
    return T, sqrt_info


def solve_amnesic(
    prob: RigProblem,
    init: RigState,
    options: RigOptions | None = None,
    motion: MotionPrior | None = None,
    max_error: float = math.inf,
    n_stamps: int | None = None,
) -> tuple[RigResult, list[int]]:
    """Solve every stamp on its own (module docstring), stamps ``0 .. n_stamps - 1`` in order
    (default: up to the last the initial state poses). What carries over from stamp ``s - 1``
    (TagSLAM's previous message set): the bag's odometry link ``(s - 1, s)`` where the problem
    has one, else the fake odometry ``motion``, else nothing; a stamp without observations is
    posed by what carries over alone (as TagSLAM poses it), or not at all. A stamp whose solve
    leaves an observation at or above ``max_error`` (``max_subgraph_error``,
    :func:`~vispose.tagslam.frame_filters.frames_above`) is thrown away, its observations unused,
    and the next stamp gets no carried prior (TagSLAM has no pose to carry). Returns the result
    and the stamps thrown away."""
    opt = replace(options or RigOptions(), corner_sigma_m=STAMP_CORNER_SIGMA, pin_ratio=1.0)
    seen = {int(f) for o in prob.obs for f in o.frame}
    last = max(init.map_T_rig, default=-1) + 1 if n_stamps is None else n_stamps
    links = {(a, b): (d, sg) for a, b, d, sg in prob.odometry}
    used = [np.zeros(len(o), dtype=bool) for o in prob.obs]
    residuals = [np.full((len(o), 4), np.nan) for o in prob.obs]
    state = RigState({}, dict(init.map_T_tag), dict(init.map_T_body), dict(init.rig_T_cam))
    out = RigResult(state, used, residuals)
    out.corner_used = [np.ones((len(o), 4), dtype=bool) for o in prob.obs]
    prev: F64 | None = None
    thrown: list[int] = []
    for s in range(last):
        carry = None
        if prev is not None and (s - 1, s) in links:
            carry = odometry_prior(prev, *links[(s - 1, s)])
        elif prev is not None and motion is not None:
            carry = carried_prior(prev, motion)
        guess = init.map_T_rig.get(s, None if carry is None else carry[0])
        if s not in seen or guess is None:
            prev = None if carry is None else carry[0]
            if prev is not None:
                state.map_T_rig[s] = prev
            continue
        sub, idx = stamp_problem(prob, s)
        if carry is not None:
            sub.rig_prior = {s: carry}
        start = RigState({s: guess}, dict(init.map_T_tag), dict(init.map_T_body), dict(init.rig_T_cam))
        try:
            r = solve_rig(sub, start, opt)
        except RuntimeError:  # the solver gave up on this stamp's system: left without a pose
            r = None
        if r is None or s not in r.state.map_T_rig:
            out.unconstrained.append(f"stamp {s}")
            prev = None
            continue
        if frames_above(sub, r, max_error, opt.pixel_noise)[0]:
            thrown.append(s)
            prev = None
            continue
        prev = r.state.map_T_rig[s]
        state.map_T_rig[s] = prev
        state.map_T_tag.update(r.state.map_T_tag)
        state.map_T_body.update(r.state.map_T_body)
        state.rig_T_cam.update(r.state.rig_T_cam)
        for c, i in enumerate(idx):
            used[c][i] = r.used[c]
            residuals[c][i] = r.residuals_px[c]
            if len(r.corner_used) > c:
                out.corner_used[c][i] = r.corner_used[c]
        out.rig_cov.update(r.rig_cov)
        out.tag_cov.update(r.tag_cov)
        out.extrinsic_cov.update(r.extrinsic_cov)
        out.factor_errors += [(k, c, int(idx[c][i]) if k == "proj" else i, e) for k, c, i, e in r.factor_errors]
        out.unconstrained += [f"{u} (stamp {s})" for u in r.unconstrained if u != f"stamp {s}"]
        out.covariance_skipped += [f"{u} (stamp {s})" for u in r.covariance_skipped]
        out.damped += [d for d in r.damped if d not in out.damped]
        out.iterations += r.iterations
        out.final_error += r.final_error
    return out, thrown


def motion_of(cfg: TagslamConfig, rig: str, watched: str | None) -> MotionPrior | None:
    """The moving body's fake odometry (the watched body's where static cameras watch it), or
    None where the config gives none (TagSLAM: both noises > 0)."""
    body = cfg.body(watched if watched is not None else rig)
    return None if body.fake_odom is None else MotionPrior(body.fake_odom, watched is not None)


def solve_tagslam(
    cfg: TagslamConfig,
    prob: RigProblem,
    init: RigState,
    options: RigOptions,
    motion: MotionPrior | None,
    odometry: bool,
    n_stamps: int,
    names: Sequence[str],
    drops: FrameDrops,
) -> tuple[RigResult, RigProblem, list[str]]:
    """The solve the config asks for: per stamp with ``amnesia``, else one batch with the fake
    odometry's links over the ``n_stamps`` stamps where the bag gives no odometry (``odometry``:
    it does; stamps without a tag are then posed through the links, as TagSLAM poses them); the
    frames above ``max_subgraph_error`` thrown away (batch: solved again without them; counted
    in ``drops`` per camera ``names``). Returns the result, the problem it solved and the
    summary lines saying how."""
    limit = cfg.max_subgraph_error
    if cfg.amnesia:
        res, thrown = solve_amnesic(prob, init, options, motion, limit, n_stamps)
        keep = not_at_stamps(prob, thrown)
        if thrown:
            drops.stamps = thrown
            prob = without_frames(prob, keep, names, drops)
            res = _restricted(res, keep)
        how = (
            ", each stamp's pose carried from the previous one by the bag's odometry"
            if prob.odometry
            else ""
            if motion is None
            else f", each stamp's pose held near the previous one ({_noise(motion)})"
        )
        n = len(res.state.map_T_rig)
        return res, prob, [f"amnesia: every stamp solved on its own from the config's priors ({n} posed){how}"]
    lines = []
    if motion is not None and not odometry:
        links = fake_odom_links(n_stamps, motion.noise, motion.watched, init.map_T_rig)
        prob.odometry = links
        chained = chain_poses(init.map_T_rig, links)
        lines.append(
            f"fake odometry: {len(links)} identity links between consecutive stamps ({_noise(motion)});"
            f" {len(chained) - len(init.map_T_rig)} stamps without a tag posed through them alone"
        )
        init = replace(init, map_T_rig=chained)
    res = solve_rig(prob, init, options)
    flagged, _ = frames_above(prob, res, limit, options.pixel_noise)
    thrown = [s for s in flagged if subgraph_error(prob, res, s, cfg.subgraph_prior, options) >= limit]
    if len(flagged) > len(thrown):
        lines.append(
            f"max_subgraph_error: {len(flagged) - len(thrown)} stamps above it in the batch kept (below it solved"
            " on their own, as TagSLAM tests them)"
        )
    keep = not_at_stamps(prob, thrown)
    if thrown:
        drops.stamps = thrown
        prob = without_frames(prob, keep, names, drops)
        res = solve_rig(
            prob, replace(init, map_T_rig={s: T for s, T in res.state.map_T_rig.items() if s not in thrown}), options
        )
    return res, prob, lines


def subgraph_error(
    prob: RigProblem, res: RigResult, stamp: int, abs_prior: tuple[float, float], options: RigOptions
) -> float:
    """TagSLAM's subgraph error of one stamp: its observations solved on their own, every value
    the batch already knows (tags, bodies, estimated extrinsics) held at the batch's estimate by
    an absolute prior of ``abs_prior`` (``subgraph_abs_prior_position_noise``, ``_rotation_``);
    the largest error of one of its observations (``inf`` where the solve fails). At most the
    batch's error of that observation (the batch holds the map tighter), so only the stamps the
    batch flags need it."""
    sub, _ = stamp_problem(prob, stamp)
    st = res.state
    pos, rot = np.full(3, abs_prior[0]), np.full(3, abs_prior[1])
    info = np.diag(1.0 / np.array([abs_prior[1]] * 3 + [abs_prior[0]] * 3))
    sub = replace(
        sub,
        tag_body={},
        body_prior={},
        tag_prior={t: PosePrior(T, pos, rot) for t, T in st.map_T_tag.items()},
        free={c: (st.rig_T_cam[c], info) for c in sub.free if c in st.rig_T_cam},
    )
    if stamp not in st.map_T_rig:
        return math.inf
    start = RigState({stamp: st.map_T_rig[stamp]}, dict(st.map_T_tag), dict(st.map_T_body), dict(st.rig_T_cam))
    opt = replace(options, corner_sigma_m=STAMP_CORNER_SIGMA, pin_ratio=1.0, covariances=False)
    try:
        r = solve_rig(sub, start, opt)
    except RuntimeError:
        return math.inf
    errors = [e[u] for e, u in zip(observation_errors(r, opt.pixel_noise), r.used)]
    return float(np.nanmax(np.concatenate(errors))) if any(e.size for e in errors) else math.inf


def _restricted(res: RigResult, keep: Sequence[NDArray[np.bool_]]) -> RigResult:
    """``res`` with its per-observation arrays restricted to ``keep`` (observation indices of
    its factor errors renumbered)."""
    new_index = [np.cumsum(k) - 1 for k in keep]
    errors = [
        (kind, c, int(new_index[c][i]) if kind == "proj" else i, e)
        for kind, c, i, e in res.factor_errors
        if kind != "proj" or keep[c][i]
    ]
    corners = [cu[k] for cu, k in zip(res.corner_used, keep)] if res.corner_used else []
    return replace(
        res,
        corner_used=corners,
        used=[u[k] for u, k in zip(res.used, keep)],
        residuals_px=[r[k] for r, k in zip(res.residuals_px, keep)],
        factor_errors=errors,
    )


def _noise(motion: MotionPrior) -> str:
    return f"fake_odom noise {motion.noise[1]:g} m, {motion.noise[0]:g} rad"


__all__ = [
    "CARRIED_SIGMA",
    "MotionPrior",
    "carried_prior",
    "motion_of",
    "solve_amnesic",
    "solve_tagslam",
    "stamp_problem",
]
