"""Covariances of a solved tag-SLAM graph (:func:`vispose.tagslam.rig_graph.solve_rig`), the one
module for both front-ends. Tag covariances are those of ``map_T_tag`` in the tag frame, pose
covariances in the pose's own frame (rotation first). What the two front-ends report differs:

* the image folder (:func:`add_covariances`): every frame's exact marginal (the map's own
  uncertainty included), scaled by the a-posteriori variance factor; a frame or tag that
  ``gtsam.Marginals`` finds indeterminate is removed with its observations;
* a rig from TagSLAM's files (:func:`rig_covariances`): tags (``p``) and estimated extrinsics
  (``e``) exact marginals, one ``gtsam.Marginals`` factorization and one query per variable (through
  the solver's :class:`~vispose.tagslam.newton.NewtonStep`, so they are exact also where it damped
  loose directions); rig poses (``x``) each stamp's exact marginal, stamps tied by odometry too.
  Where the solver damped loose directions (no ``gtsam.Marginals``, so no joint marginal of the
  map) the stamps get the covariance *given the map*, a lower bound, said so in
  ``covariance_skipped``. Then the poses with other minima (a stamp or a moving body resting on
  one tag) are widened (:func:`vispose.tagslam.ambiguity.inflate_ambiguous_stamps`).

Both front-ends' frame / stamp marginals come from one pass,
:func:`vispose.tagslam.stamp_cov.stamp_marginals` (``A^-1 + A^-1 B S B^T A^-1``).

One failing query costs only its own covariance, named in the report (``covariance_skipped`` on the bag path).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vispose.tagslam.ambiguity import inflate_ambiguous_stamps
from vispose.tagslam.newton import indeterminate
from vispose.tagslam.problem import NMOV, moving_keys
from vispose.tagslam.stamp_cov import first_line, is_pose, stamp_marginals, whitened_jacobian


def add_covariances(out: Any, graph: Any, result: Any, obs: Any, opt: Any) -> None:
    """The a-posteriori variance factor and the pose covariances of a solved image-folder graph
    into ``out`` (a :class:`~vispose.tagslam.graph.GraphResult`; ``opt`` its ``GraphOptions``); variables
    ``gtsam.Marginals`` finds indeterminate are removed from ``out`` with their observations."""
    kept = out.corner_used & out.used[:, None]
    dof = 2 * int(kept.sum()) - 6 * (len(out.world_T_cam) + len(out.world_T_tag))
    used_res = out.residuals_px[kept]
    out.variance_factor = float(np.sum((used_res / opt.pixel_noise) ** 2) / dof) if dof > 0 else 1.0
    try:
        _covariances(out, graph, result, obs, opt)
    except RuntimeError:
        out.cam_cov.clear()
        out.tag_cov.clear()
    if out.unconstrained:  # variables Marginals found indeterminate were removed
        posed = np.array(
            [int(f) in out.world_T_cam and int(t) in out.world_T_tag for f, t in zip(obs.frame, obs.tag)],
            dtype=bool,
        )
        out.used &= posed
        out.residuals_px[~posed] = np.nan


def _without(graph: Any, values: Any, drop: set[int]) -> tuple[Any, Any]:
    """The graph and values without the variables ``drop`` (and the factors touching them)."""
    import gtsam

    g2 = gtsam.NonlinearFactorGraph()
    for j in range(graph.size()):
        f = graph.at(j)
        if f is not None and not (set(f.keys()) & drop):
            g2.add(f)
    v2 = gtsam.Values()
    for k in values.keys():
        if k not in drop:
            v2.insert(k, values.atPose3(k) if is_pose(k) else values.atPoint3(k))
    return g2, v2


def _marginals(graph: Any, result: Any, out: Any) -> tuple[Any, Any, Any]:
    """``gtsam.Marginals``; a frame or tag it finds indeterminate is reported and left out."""
    import gtsam
    from gtsam.symbol_shorthand import L, P, W, X

    for _ in range(20):
        try:
            return gtsam.Marginals(graph, result), graph, result
        except RuntimeError as exc:
            found = indeterminate(exc)
            if found is None:
                raise
            kind, idx = found
            if kind == "frame":
                drop = {X(idx)}
                out.world_T_cam.pop(idx, None)
            elif kind == "moving":  # a moving body at one frame (the folder's camera is constant on the rig)
                k, f = idx % NMOV, idx // NMOV
                drop = set(moving_keys(k, f))
                out.world_T_body[list(out.world_T_body)[k]].pop(f, None)
                kind, idx = f"{list(out.world_T_body)[k]} at frame", f
            else:
                drop = {P(idx)} | {W(4 * idx + k) for k in range(4)} | {L(4 * idx + k) for k in range(4)}
                out.world_T_tag.pop(idx, None)
            out.unconstrained.append(f"{kind} {idx}")
            graph, result = _without(graph, result, drop)
            # frames that only saw a removed tag are indeterminate now; the next pass finds them
    raise RuntimeError("too many indeterminate variables")


def _covariances(out: Any, graph: Any, result: Any, obs: Any, opt: Any) -> None:
    """Marginal covariances (scaled by the a-posteriori variance factor) into ``out``.

    Tags and moving bodies: ``gtsam.Marginals``. Frames: the exact ``A^-1 + A^-1 B S B^T A^-1``
    of :func:`~vispose.tagslam.stamp_cov.stamp_marginals` (the bag path's pass; frames tied by the
    motion prior along their chain), instead of one Bayes-tree query per frame (still the way
    for a frame it gives only a lower bound, and with ``covariance_method="marginals"``).
    """
    from gtsam.symbol_shorthand import P, X

    scale = out.variance_factor
    marg, graph, result = _marginals(graph, result, out)
    tags = sorted(out.world_T_tag)
    for t in tags:
        cov_p = np.asarray(marg.marginalCovariance(P(t)))
        out.tag_cov[t] = scale * adjoint_covariance(result.atPose3(P(t)), cov_p)
    for k, (name, poses) in enumerate(out.world_T_body.items()):  # moving bodies: map_T_body, body frame
        keys = {f: moving_keys(k, f)[0] for f in poses}
        out.body_cov[name] = {
            f: scale * np.asarray(marg.marginalCovariance(d)) for f, d in keys.items() if result.exists(d)
        }
    frames = sorted(out.world_T_cam)
    exact: dict[int, np.ndarray] = {}
    if opt.covariance_method != "marginals":
        exact, given, _ = stamp_marginals(graph, result, frames, marg)
        lower = {f for ss in given.values() for f in ss}  # those get their exact marginal below
        exact = {f: c for f, c in exact.items() if f not in lower}
    for f in frames:  # a lower bound there, or asked for: one Bayes-tree query per frame
        out.cam_cov[f] = scale * (exact[f] if f in exact else np.asarray(marg.marginalCovariance(X(f))))


def _stamp_blocks(graph: Any, result: Any, stamps: list[int], marg: Any, skipped: list[str]) -> dict[int, np.ndarray]:
    """:func:`stamp_marginals` of the bag path: stamps tied to others, or all of them without
    ``marg``, get ``A^-1``, the covariance given everything else (a lower bound), said in
    ``skipped``, as is each stamp that gets none, with its reason."""
    out, given, missing = stamp_marginals(graph, result, stamps, marg, skipped)
    lines = {f"stamp covariances skipped ({why})": ss for why, ss in missing.items() if ss}
    lines.update({f"stamp covariances given the map only, a lower bound ({why})": ss for why, ss in given.items()})
    for what, ss in lines.items():
        more = f", ... ({len(ss) - 5} more)" if len(ss) > 5 else ""
        skipped.append(f"{len(ss)} {what}: " + ", ".join(map(str, ss[:5])) + more)
    return out


def rig_covariances(
    out: Any, graph: Any, result: Any, prob: Any, step: Any = None, pixel_noise: float | None = None
) -> None:
    """Fill ``out.tag_cov``, ``out.extrinsic_cov``, ``out.rig_cov``, ``out.moving_cov`` (the other
    moving bodies' ``map_T_body`` per stamp, body frame) and ``out.moving_rig_cov`` (their
    ``rig_T_body``, the body seen from the rig: the solver's ``r`` key) of a RigResult (see the module
    docstring). ``step``: the solver's :class:`~vispose.tagslam.newton.NewtonStep`, so that the
    marginals go the way the steps went (exact also where it damped loose directions).
    ``pixel_noise``: the corners' noise, for widening the poses that have other minima
    (:func:`vispose.tagslam.ambiguity.inflate_ambiguous_stamps`; None: not widened)."""
    import gtsam
    from gtsam.symbol_shorthand import E, P

    tags = [t for t in sorted({*out.state.map_T_tag, *out.state.body_T_tag}) if result.exists(P(t))]
    cams = [c for c in sorted(prob.free) if result.exists(E(c))]
    moving = {ks: moving_keys(*ks)[0] for ks in sorted(out.state.map_T_moving)}
    moving = {ks: key for ks, key in moving.items() if result.exists(key)}
    seen = {ks: moving_keys(*ks)[1] for ks in moving}  # body_T_rig: the body seen from the rig
    seen = {ks: key for ks, key in seen.items() if result.exists(key)}
    keys = [P(t) for t in tags] + [E(c) for c in cams] + list(moving.values()) + list(seen.values())
    names = {**{P(t): f"tag {t}" for t in tags}, **{E(c): f"camera {c} extrinsics" for c in cams}}
    names.update({key: f"{prob.moving[k]} at stamp {s}" for (k, s), key in moving.items()})
    names.update({key: f"{prob.moving[k]} seen from the rig at stamp {s}" for (k, s), key in seen.items()})
    marg = None  # GTSAM's marginals, unless the solver damped the system (then its own)
    if step is None or not step.active:
        try:
            marg = gtsam.Marginals(graph, result)
        except RuntimeError as exc:  # the factorization itself (a step asks again, key by key)
            if step is None:
                out.covariance_skipped.append(f"{len(keys)} tag/extrinsic covariances skipped: {first_line(exc)}")
    covs = _rig_marginals(graph, result, marg, step, keys, names, out.covariance_skipped)
    out.moving_cov.update({ks: covs[key] for ks, key in moving.items() if key in covs})
    out.moving_rig_cov.update(
        {ks: adjoint_covariance(result.atPose3(key), covs[key]) for ks, key in seen.items() if key in covs}
    )  # rig_T_body's, body frame, from body_T_rig's (as the image folder's cam_T_body)
    for t in tags:
        if P(t) in covs:
            out.tag_cov[t] = adjoint_covariance(result.atPose3(P(t)), covs[P(t)])
    for c in cams:
        if E(c) in covs:
            low = float(np.linalg.eigvalsh(0.5 * (covs[E(c)] + covs[E(c)].T))[0])
            if low > 0:
                out.extrinsic_cov[c] = covs[E(c)]
            else:  # a marginal from an ill-conditioned system (camera_poses.yaml could not write it)
                out.covariance_skipped.append(f"camera {c} extrinsics: not positive definite (eigenvalue {low:.3g})")
    stamps = sorted(out.state.map_T_rig)
    out.rig_cov.update(_stamp_blocks(graph, result, stamps, marg, out.covariance_skipped))
    if pixel_noise is not None:
        inflate_ambiguous_stamps(out, prob, pixel_noise, graph, result)


def adjoint_covariance(pose: Any, cov: np.ndarray) -> np.ndarray:
    """The covariance ``Ad cov Ad^T`` of ``pose``'s inverse, from ``cov`` of ``pose`` (a
    ``gtsam.Pose3``; both in the tangent of the pose's own frame, rotation first): the graph holds
    ``tag_T_world``, the outputs ``world_T_tag`` (``eta = -Ad(tag_T_world) xi``)."""
    ad = pose.AdjointMap()
    return np.asarray(ad @ cov @ ad.T)


def _rig_marginals(
    graph: Any, result: Any, marg: Any, step: Any, keys: list[int], names: dict[int, str], skipped: list[str]
) -> dict[int, np.ndarray]:
    """The marginal covariances of ``keys``: from ``marg`` (a ``gtsam.Marginals``) where given, else
    through the damped ``step`` (:meth:`~vispose.tagslam.newton.NewtonStep.marginal_covariances`;
    neither: none, the factorization failed). Where a query fails (a RuntimeError, or an
    IndexError: a key GTSAM's Bayes tree does not hold) each key is asked alone, and each one that
    still fails is appended to ``skipped`` with its reason: one bad variable costs its own
    covariance, not every covariance."""

    def ask(ks: list[int]) -> dict[int, np.ndarray]:
        if marg is not None:
            return {k: np.asarray(marg.marginalCovariance(k)) for k in ks}
        return dict(step.marginal_covariances(graph, result, ks))

    if marg is None and step is None:
        return {}
    try:
        return ask(keys)
    except (RuntimeError, IndexError):
        pass
    covs: dict[int, np.ndarray] = {}
    for k in keys:  # one key at a time, only on this failure path
        try:
            covs.update(ask([k]))
        except (RuntimeError, IndexError) as exc:
            skipped.append(f"{names[k]} covariance skipped: {first_line(exc)}")
    return covs


__all__ = [
    "add_covariances",
    "adjoint_covariance",
    "first_line",
    "is_pose",
    "rig_covariances",
    "stamp_marginals",
    "whitened_jacobian",
]
