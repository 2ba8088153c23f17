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
``0.001^2 + fake^2`` per direction (the bolted pose composed with the identity motion,
:func:`~vispose.tagslam.fake_odom.motion_covariance`).
Stamps whose own solve fails are left without a pose and listed as unconstrained.
Every other moving body's previous pose is carried the same way (a prior on its pose there);
a pose carried alone (the body not seen) has the previous covariance moved along plus the
motion's (:func:`_carried`).

The result merges the per-stamp solves: each stamp's pose, covariance and observations' use and
residuals from its own solve; tags, bodies and extrinsics as the last stamp that solved them left
them (TagSLAM writes its last graph's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.tagslam.factors import pose3
from vispose.tagslam.fake_odom import fake_noise, fake_odom_links, motion_covariance, moving_fake_links
from vispose.tagslam.frame_filters import FrameDrops, frames_above, not_at_stamps, observation_errors, without_frames
from vispose.tagslam.odometry import chain_moving, chain_poses
from vispose.tagslam.rig_graph import RigOptions, RigProblem, RigResult, RigState, solve_rig
from vispose.tagslam.tagslam_config import PosePrior, TagslamConfig
from vispose.transforms import invert_T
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
    """The moving body's fake odometry ``(rotation rad, translation m)``."""

    noise: tuple[float, float]


def stamp_problem(prob: RigProblem, stamp: int) -> tuple[RigProblem, list[NDArray[np.int64]]]:
    """The problem with only ``stamp``'s observations (all priors kept, no odometry, no carried
    priors) and, per camera, the indices of those observations in ``prob``."""
    idx = [np.flatnonzero(o.frame == stamp) for o in prob.obs]
    obs = [o.subset(o.frame == stamp) for o in prob.obs]
    return replace(prob, obs=obs, odometry=[], rig_prior={}, moving_odometry={}, moving_prior={}), idx


def carried_prior(prev_T: F64, motion: MotionPrior) -> tuple[F64, F64]:
    """The previous stamp's pose as a prior on the current one: ``(map_T_rig, sqrt-information)``."""
    return _sqrt_info(prev_T, motion_covariance(motion.noise))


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


Link = tuple[F64, F64]  # (body_a_T_body_b, sigmas rotation first) of one odometry link


@dataclass(frozen=True)
class _Held:
    """A body's pose at a stamp, to carry into the next one, with its covariance (6x6, rotation
    first, the body's tangent; None where not known)."""

    T: F64
    cov: F64 | None = None


def _carried(prev: _Held | None, link: Link | None, motion: MotionPrior | None) -> tuple[tuple[F64, F64], _Held] | None:
    """What carries a body's pose over from the previous stamp: the bag's odometry link, else the
    fake odometry ``motion``, else nothing (also where there is no previous pose). Returns the
    prior on the current pose (TagSLAM's) and the pose carried with its covariance: the previous
    one's moved along (``Ad(delta^-1) cov Ad(delta^-1)^T``) plus the motion's, an honest figure
    where the body is not seen again (TagSLAM's bolt would claim 1 mm)."""
    if prev is None:
        return None
    if link is not None:
        prior, motion_cov = odometry_prior(prev.T, *link), np.diag(np.asarray(link[1], dtype=np.float64) ** 2)
        ad = pose3(invert_T(link[0])).AdjointMap()  # GTSAM's, rotation first
        moved = None if prev.cov is None else ad @ prev.cov @ ad.T
    elif motion is not None:
        prior, motion_cov, moved = carried_prior(prev.T, motion), motion_covariance(motion.noise), prev.cov
    else:
        return None
    return prior, _Held(prior[0], None if moved is None else moved + motion_cov)


@dataclass
class _Carry:
    """The poses carried into the next stamp: the rig's and each other moving body's."""

    rig: _Held | None = None
    moving: dict[int, _Held] = field(default_factory=dict)


def _merge(out: RigResult, r: RigResult, idx: list[NDArray[np.int64]], s: int) -> None:
    """One stamp's solve into the merged result: its stamp's pose (the caller's), tags, bodies and
    extrinsics as it left them, its observations' use and residuals, covariances and notes."""
    state = out.state
    state.map_T_tag.update(r.state.map_T_tag)
    state.map_T_body.update(r.state.map_T_body)
    state.rig_T_cam.update(r.state.rig_T_cam)
    state.body_T_tag.update(r.state.body_T_tag)
    for c, i in enumerate(idx):
        out.used[c][i] = r.used[c]
        out.residuals_px[c][i] = r.residuals_px[c]
        if len(r.corner_used) > c:
            out.corner_used[c][i] = r.corner_used[c]
    out.rig_cov.update(r.rig_cov)
    out.tag_cov.update(r.tag_cov)
    out.extrinsic_cov.update(r.extrinsic_cov)
    out.moving_cov.update(r.moving_cov)
    out.moving_rig_cov.update(r.moving_rig_cov)
    out.factor_errors += [(k, c, int(idx[c][i]) if k == "proj" else i, e) for k, c, i, e in r.factor_errors]
    out.unconstrained += [f"{u} (stamp {s})" for u in r.unconstrained if u != f"stamp {s}"]
    out.covariance_skipped += [f"{u} (stamp {s})" for u in r.covariance_skipped]
    out.damped += [d for d in r.damped if d not in out.damped]
    out.iterations += r.iterations
    out.final_error += r.final_error


def _solve_stamp(
    prob: RigProblem,
    init: RigState,
    opt: RigOptions,
    s: int,
    guess: F64,
    carry: tuple[F64, F64] | None,
    moving: dict[int, tuple[F64, F64]],
) -> tuple[RigResult | None, list[NDArray[np.int64]], RigProblem]:
    """Stamp ``s`` solved on its own: the rig from ``guess`` with the ``carry`` prior, each moving
    body with its carried prior (``moving``) from the batch's initial pose there, else the carried
    one; None where the solver gives up or leaves the stamp without a pose."""
    sub, idx = stamp_problem(prob, s)
    if carry is not None:
        sub.rig_prior = {s: carry}
    sub.moving_prior = {(k, s): c for k, c in moving.items()}
    start_moving = {(k, s): c[0] for k, c in moving.items()}
    start_moving.update({(k, ss): T for (k, ss), T in init.map_T_moving.items() if ss == s})
    start = RigState(
        {s: guess},
        dict(init.map_T_tag),
        dict(init.map_T_body),
        dict(init.rig_T_cam),
        dict(init.body_T_tag),
        start_moving,
    )
    try:
        r = solve_rig(sub, start, opt)
    except RuntimeError:  # the solver gave up on this stamp's system: left without a pose
        return None, idx, sub
    return (r if s in r.state.map_T_rig else None), idx, sub


def solve_amnesic(
    prob: RigProblem,
    init: RigState,
    options: RigOptions | None = None,
    motion: MotionPrior | None = None,
    max_error: float = math.inf,
    n_stamps: int | None = None,
    moving_motion: Mapping[int, MotionPrior] | None = None,
    withheld: Sequence[NDArray[np.bool_]] | None = None,
) -> tuple[RigResult, list[int]]:
    """Solve every stamp on its own (module docstring), stamps ``0 .. n_stamps - 1`` in order
    (default: up to the last the initial state poses). What carries over from stamp ``s - 1``
    (TagSLAM's previous message set), for the rig and for each other moving body: the bag's
    odometry link ``(s - 1, s)`` where the problem has one (``odometry``, ``moving_odometry``),
    else the fake odometry (``motion``, ``moving_motion`` per moving body), else nothing; a body
    not seen at a stamp is posed by what carries over alone (as TagSLAM poses it), or not at all.
    A stamp whose solve leaves an observation at or above ``max_error`` (``max_subgraph_error``,
    :func:`~vispose.tagslam.frame_filters.frames_above`, those ``withheld`` from initialisation
    not judged) is thrown away, its observations unused,
    and the next stamp gets no carried prior (TagSLAM has no pose to carry). Returns the result
    and the stamps thrown away."""
    opt = replace(options or RigOptions(), corner_sigma_m=STAMP_CORNER_SIGMA, pin_ratio=1.0)
    seen = {int(f) for o in prob.obs for f in o.frame}
    last = max(init.map_T_rig, default=-1) + 1 if n_stamps is None else n_stamps
    links = {(a, b): (d, sg) for a, b, d, sg in prob.odometry}
    mlinks = {k: {(a, b): (d, sg) for a, b, d, sg in ls} for k, ls in prob.moving_odometry.items()}
    mmotion = dict(moving_motion or {})
    used = [np.zeros(len(o), dtype=bool) for o in prob.obs]
    residuals = [np.full((len(o), 4), np.nan) for o in prob.obs]
    state = RigState({}, dict(init.map_T_tag), dict(init.map_T_body), dict(init.rig_T_cam), dict(init.body_T_tag))
    out = RigResult(state, used, residuals)
    out.corner_used = [np.ones((len(o), 4), dtype=bool) for o in prob.obs]
    prev = _Carry()
    thrown: list[int] = []
    for s in range(last):
        carry = _carried(prev.rig, links.get((s - 1, s)), motion)
        moving = {
            k: c
            for k, held in prev.moving.items()
            if (c := _carried(held, mlinks.get(k, {}).get((s - 1, s)), mmotion.get(k))) is not None
        }
        carried = _Carry(None if carry is None else carry[1], {k: c[1] for k, c in moving.items()})
        guess = init.map_T_rig.get(s, None if carried.rig is None else carried.rig.T)
        if s not in seen or guess is None:  # posed by what carries over alone, or not at all
            prev = carried
            _record(out, s, carried)
            continue
        priors = {k: c[0] for k, c in moving.items()}
        r, idx, sub = _solve_stamp(prob, init, opt, s, guess, None if carry is None else carry[0], priors)
        if r is None:
            out.unconstrained.append(f"stamp {s}")
            prev = _Carry()
            continue
        judged = None if withheld is None else [w[i] for w, i in zip(withheld, idx)]
        if frames_above(sub, r, max_error, opt.pixel_noise, judged)[0]:
            thrown.append(s)
            prev = _Carry()
            continue
        solved = {k: _Held(T, r.moving_cov.get((k, ss))) for (k, ss), T in r.state.map_T_moving.items() if ss == s}
        prev = _Carry(_Held(r.state.map_T_rig[s], r.rig_cov.get(s)), {**carried.moving, **solved})
        _merge(out, r, idx, s)
        _record(out, s, prev)
    return out, thrown


def _record(out: RigResult, s: int, poses: _Carry) -> None:
    """Stamp ``s``'s poses, and their covariances where known, into the merged result."""
    if poses.rig is not None:
        out.state.map_T_rig[s] = poses.rig.T
        if poses.rig.cov is not None:
            out.rig_cov[s] = poses.rig.cov
    for k, held in poses.moving.items():
        out.state.map_T_moving[(k, s)] = held.T
        if held.cov is not None:
            out.moving_cov[(k, s)] = held.cov


def motion_of(cfg: TagslamConfig, rig: str) -> MotionPrior | None:
    """The rig's fake odometry, or None where the config gives none (TagSLAM: both noises > 0; a
    rig without its own while another moving body has one:
    :func:`~vispose.tagslam.fake_odom.fake_noise`)."""
    noise = fake_noise(cfg, rig)
    return None if noise is None else MotionPrior(noise)


def _moving_motion(cfg: TagslamConfig, prob: RigProblem) -> dict[int, MotionPrior]:
    """The fake odometry of the moving bodies besides the rig, where the bag gives no odometry at
    all (TagSLAM fakes it only for message sets without odometry)."""
    if prob.odometry or prob.moving_odometry:
        return {}
    return {k: MotionPrior(n) for k, name in enumerate(prob.moving) if (n := fake_noise(cfg, name)) is not None}


def _solve_amnesia(
    cfg: TagslamConfig,
    prob: RigProblem,
    init: RigState,
    options: RigOptions,
    motion: MotionPrior | None,
    n_stamps: int,
    names: Sequence[str],
    drops: FrameDrops,
    withheld: Sequence[NDArray[np.bool_]] | None = None,
) -> tuple[RigResult, RigProblem, list[str]]:
    """``amnesia``: :func:`solve_amnesic`, the stamps it throws away dropped and counted."""
    moving = _moving_motion(cfg, prob)
    res, thrown = solve_amnesic(prob, init, options, motion, cfg.max_subgraph_error, n_stamps, moving, withheld)
    keep = not_at_stamps(prob, thrown)
    if thrown:
        drops.stamps = thrown
        prob = without_frames(prob, keep, names, drops)
        check_left(cfg, prob, thrown)
        res = _restricted(res, keep)
    how = (
        ", each stamp's pose carried from the previous one by the bag's odometry"
        if prob.odometry
        else ""
        if motion is None
        else f", each stamp's pose held near the previous one ({_noise(motion)})"
    )
    n = len(res.state.map_T_rig)
    lines = [f"amnesia: every stamp solved on its own from the config's priors ({n} posed){how}"]
    for k, name in enumerate(prob.moving):
        via = "its odometry" if k in prob.moving_odometry else _noise(moving[k]) if k in moving else None
        if via is not None:
            lines.append(f"amnesia: moving body {name}'s pose carried from the previous stamp ({via})")
    return res, prob, lines


def _fake_links(
    cfg: TagslamConfig, prob: RigProblem, init: RigState, motion: MotionPrior | None, odometry: bool, n_stamps: int
) -> tuple[RigState, list[str]]:
    """The batch's fake odometry where the bag gives none: the rig's links (``motion``) and the
    other moving bodies' (:func:`~vispose.tagslam.fake_odom.moving_fake_links`) into ``prob``; the
    initial state extended along them and along the moving bodies' odometry; the summary's lines."""
    lines = []
    if motion is not None and not odometry and not prob.moving_odometry:
        links = fake_odom_links(n_stamps, motion.noise)
        prob.odometry = links
        chained = chain_poses(init.map_T_rig, links)
        lines.append(
            f"fake odometry: {len(links)} identity links between consecutive stamps ({_noise(motion)});"
            f" {len(chained) - len(init.map_T_rig)} stamps without a tag posed through them alone"
        )
        init = replace(init, map_T_rig=chained)
    if not odometry and not prob.moving_odometry:
        prob.moving_odometry, more = moving_fake_links(cfg, prob.moving, n_stamps)
        lines += more
    return replace(init, map_T_moving=chain_moving(init.map_T_moving, prob.moving_odometry)), lines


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
    withheld: Sequence[NDArray[np.bool_]] | None = None,
) -> tuple[RigResult, RigProblem, list[str]]:
    """The solve the config asks for: per stamp with ``amnesia``, else one batch with the fake
    odometry's links over the ``n_stamps`` stamps where the bag gives no odometry (``odometry``:
    it does for the rig; ``prob.moving_odometry``: for another moving body; stamps without a tag
    are then posed through the links, as TagSLAM poses them); the frames above
    ``max_subgraph_error`` thrown away (batch: solved again without them; counted in ``drops``
    per camera ``names``; the observations ``withheld`` from initialisation, per camera, are
    neither judged nor in a stamp's subgraph, as TagSLAM's). Returns the result, the problem it
    solved and the summary lines saying how."""
    limit = cfg.max_subgraph_error
    if cfg.amnesia:
        return _solve_amnesia(cfg, prob, init, options, motion, n_stamps, names, drops, withheld)
    init, lines = _fake_links(cfg, prob, init, motion, odometry, n_stamps)
    res = solve_rig(prob, init, options)
    flagged, _ = frames_above(prob, res, limit, options.pixel_noise, withheld)
    judged = prob if withheld is None else replace(prob, obs=[o.subset(~w) for o, w in zip(prob.obs, withheld)])
    thrown = [s for s in flagged if subgraph_error(judged, res, s, cfg.subgraph_prior, options, limit) >= limit]
    if len(flagged) > len(thrown):
        lines.append(
            f"max_subgraph_error: {len(flagged) - len(thrown)} stamps above it in the batch kept (below it solved"
            " on their own, as TagSLAM tests them)"
        )
    keep = not_at_stamps(prob, thrown)
    if thrown:
        drops.stamps = thrown
        prob = without_frames(prob, keep, names, drops)
        check_left(cfg, prob, thrown)
        res = solve_rig(
            prob, replace(init, map_T_rig={s: T for s, T in res.state.map_T_rig.items() if s not in thrown}), options
        )
    return res, prob, lines


def check_left(cfg: TagslamConfig, prob: RigProblem, thrown: Sequence[int]) -> None:
    """An error naming the count where ``max_subgraph_error`` threw every stamp away (nothing is
    left to solve: a tag map or prior that disagrees with the detections, or a limit too low)."""
    if not any(len(o) for o in prob.obs):
        raise VisposeError(
            f"every stamp with tags ({len(thrown)}) was thrown away above max_subgraph_error"
            f" {cfg.max_subgraph_error:g}: no observation is left to solve",
            path=cfg.source,
            hint="check the tag and body poses given as priors against the detections, or raise"
            " max_subgraph_error in tagslam_parameters",
        )


def subgraph_error(
    prob: RigProblem,
    res: RigResult,
    stamp: int,
    abs_prior: tuple[float, float],
    options: RigOptions,
    limit: float = math.inf,
) -> float:
    """TagSLAM's subgraph error of one stamp: its observations solved on their own, every value
    the batch already knows (tags, bodies, estimated extrinsics) held at the batch's estimate by
    an absolute prior of ``abs_prior`` (``subgraph_abs_prior_position_noise``, ``_rotation_``);
    the largest error of one of its observations (``inf`` where the solve fails). At most the
    batch's error of that observation (the batch holds the map tighter), so only the stamps the
    batch flags need it. The solve stops once the subgraph's whole error is below ``limit / 4``
    (``max_subgraph_error``; :func:`~vispose.tagslam.rig_graph.solve_rig`'s ``stop_below``):
    every observation's error at the optimum is then below ``limit / 2`` (its corner factors'
    at most a quarter of it, and the corners sit within their ties' fraction of a millimetre of
    the tag pose it is computed from), so the stamp is kept either way; the largest error at that
    iterate is returned (test_20: its 185 flagged stamps in 1.3 Gauss-Newton iterations each
    instead of 6.1, 1.0 s CPU against 1.9 s; every one kept either way)."""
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
        # a moving body's tags too, at the batch's body_T_tag; its pose at the stamp solved afresh
        moving_tag={
            t: (k, PosePrior(st.body_T_tag[t], pos, rot) if t in st.body_T_tag else None)
            for t, (k, _) in sub.moving_tag.items()
        },
        rig_tag={t: PosePrior(st.body_T_tag[t], pos, rot) if t in st.body_T_tag else None for t in sub.rig_tag},
    )
    if stamp not in st.map_T_rig:
        return math.inf
    moving = {ks: T for ks, T in st.map_T_moving.items() if ks[1] == stamp}
    start = RigState(
        {stamp: st.map_T_rig[stamp]},
        dict(st.map_T_tag),
        dict(st.map_T_body),
        dict(st.rig_T_cam),
        dict(st.body_T_tag),
        moving,
    )
    opt = replace(options, corner_sigma_m=STAMP_CORNER_SIGMA, pin_ratio=1.0, covariances=False)
    try:
        r = solve_rig(sub, start, opt, limit / 4 if math.isfinite(limit) else -math.inf)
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
