"""Covariances of a solved tag-SLAM graph (:func:`vispose.tagslam.rig_graph.solve_rig`), the one
module for both front-ends. Tag covariances are those of ``map_T_tag`` in the tag frame, pose
covariances in the pose's own frame (rotation first). What the two front-ends report differs:

* the image folder (:func:`add_covariances`): every frame's exact marginal (the map's own
  uncertainty included), scaled by the a-posteriori variance factor; a frame or tag that
  ``gtsam.Marginals`` finds indeterminate is removed with its observations. Without a motion
  prior a frame only touches its tags' corners, so its marginal is exactly
  ``A^-1 + A^-1 B S B^T A^-1`` (A: the frame's own information, B: its coupling to the corners, S:
  the corners' joint marginal covariance), in one vectorized pass;
* a rig from TagSLAM's files (:func:`rig_covariances`): tags (``p``) and estimated extrinsics
  (``e``) exact marginals, one ``gtsam.Marginals`` factorization and one query per variable (through
  the solver's :class:`~vispose.tagslam.newton.NewtonStep`, so they are exact also where it damped
  loose directions); rig poses (``x``) the covariance of each stamp's pose *given the map* (tags,
  bodies, extrinsics), from that stamp's own block of the information matrix (its ``x`` and the
  ``y`` of its estimated cameras, eliminated together): a lower bound on the marginal, one small
  inverse per stamp instead of one Bayes-tree query per stamp (30 s for 3,000 stamps).

One failing query costs only its own covariance, named in the report (``covariance_skipped`` on the bag path).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vispose.tagslam.newton import indeterminate
from vispose.tagslam.problem import NCAM, NMOV, moving_keys


def whitened_jacobian(graph: Any, result: Any) -> tuple[Any, dict[int, int]]:
    """The whitened sparse Jacobian (scipy CSC) of ``graph`` linearized at ``result``, and the
    first column of each variable (keys in sorted order, 6 columns a pose, 3 a point)."""
    from scipy import sparse

    keys = sorted(int(k) for k in result.keys())
    dims = [6 if is_pose(k) else 3 for k in keys]
    start = dict(zip(keys, np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.int64).tolist()))
    trip = np.asarray(graph.linearize(result).sparseJacobian_())
    rows, cols, vals = trip[0].astype(np.int64) - 1, trip[1].astype(np.int64) - 1, trip[2]
    n = int(sum(dims))
    keep = cols < n  # the last column is the right-hand side
    J = sparse.csc_matrix((vals[keep], (rows[keep], cols[keep])), shape=(int(rows.max()) + 1, n))
    return J, start


def is_pose(key: int) -> bool:
    """A Pose3 variable of the graph (rig, camera, tag, extrinsic, body), not a corner point."""
    import gtsam

    return chr(gtsam.Symbol(key).chr()) in "xypebdrv"


def first_line(exc: Exception) -> str:
    """The first non-empty line of an exception's message (GTSAM's start with a newline)."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return (lines[0] if lines else type(exc).__name__)[:80]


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

    Tags: ``gtsam.Marginals.jointMarginalCovariance`` of the map. Frames: without a motion prior
    a frame only touches its tags' corners, so its marginal is exactly
    ``A^-1 + A^-1 B S B^T A^-1`` (A: the frame's own information, B: its coupling to the corners,
    S: the corners' joint marginal covariance), assembled from the linearized factors in one
    vectorized pass instead of one Bayes-tree query per frame.
    """
    import gtsam
    from gtsam.symbol_shorthand import P, W, X

    scale = out.variance_factor
    marg, graph, result = _marginals(graph, result, out)
    tags = sorted(out.world_T_tag)
    for t in tags:
        cov_p = np.asarray(marg.marginalCovariance(P(t)))
        ad = result.atPose3(P(t)).AdjointMap()  # eta(world_T_tag) = -Ad(tag_T_world) xi
        out.tag_cov[t] = scale * (ad @ cov_p @ ad.T)
    for k, (name, poses) in enumerate(out.world_T_body.items()):  # moving bodies: map_T_body, body frame
        keys = {f: moving_keys(k, f)[0] for f in poses}
        out.body_cov[name] = {
            f: scale * np.asarray(marg.marginalCovariance(d)) for f, d in keys.items() if result.exists(d)
        }
    frames = sorted(out.world_T_cam)
    if opt.motion_sigmas is not None or opt.covariance_method == "marginals" or not frames:
        for f in frames:
            out.cam_cov[f] = scale * np.asarray(marg.marginalCovariance(X(f)))
        return
    wkeys = [W(4 * t + k) for t in tags for k in range(4)]
    kv = gtsam.KeyVector(wkeys)
    joint = marg.jointMarginalCovariance(kv)
    nw = len(wkeys)
    S = np.zeros((3 * nw, 3 * nw))
    for i, ki in enumerate(wkeys):
        for j in range(i, nw):
            blk = np.asarray(joint.at(ki, wkeys[j]))
            S[3 * i : 3 * i + 3, 3 * j : 3 * j + 3] = blk
            S[3 * j : 3 * j + 3, 3 * i : 3 * i + 3] = blk.T
    J, start = whitened_jacobian(graph, result)
    xcols = np.concatenate([start[int(X(f))] + np.arange(6) for f in frames])
    wcols = np.concatenate([start[int(k)] + np.arange(3) for k in wkeys])
    Jx, Jw = J[:, xcols], J[:, wcols]
    Hxx = (Jx.T @ Jx).tocoo()
    fr, fc = Hxx.row // 6, Hxx.col // 6
    if np.any(fr != fc):  # frames coupled directly: not the structure this shortcut needs
        for f in frames:
            out.cam_cov[f] = scale * np.asarray(marg.marginalCovariance(X(f)))
        return
    H = np.zeros((len(frames), 6, 6))
    H[fr, Hxx.row % 6, Hxx.col % 6] = Hxx.data
    B = np.asarray((Jx.T @ Jw).todense()).reshape(len(frames), 6, 3 * nw)
    Hinv = np.linalg.inv(H)
    HB = Hinv @ B
    cov = Hinv + HB @ S[None] @ np.swapaxes(HB, 1, 2)
    for n, f in enumerate(frames):
        out.cam_cov[f] = scale * cov[n]


def _stamp_blocks(graph: Any, result: Any, stamps: list[int], skipped: list[str]) -> dict[int, np.ndarray]:
    """Per stamp, the 6x6 covariance of ``x(s)`` given every variable outside the stamp; a stamp
    that gets none is appended to ``skipped`` with its reason."""
    import gtsam

    J, start = whitened_jacobian(graph, result)
    keys = sorted(start)
    per_stamp: dict[int, list[int]] = {}
    for k in keys:
        sym = gtsam.Symbol(k)
        if chr(sym.chr()) == "x":
            per_stamp.setdefault(int(sym.index()), []).insert(0, k)
        elif chr(sym.chr()) == "y":
            per_stamp.setdefault(int(sym.index()) // NCAM, []).append(k)
    out = {}
    missing: dict[str, list[int]] = {}
    for s in stamps:
        ks = per_stamp.get(s)
        if not ks:
            missing.setdefault("not in the solved graph", []).append(s)
            continue
        idx = np.concatenate([start[k] + np.arange(6) for k in ks])
        Js = J[:, idx]
        H = (Js.T @ Js).toarray()
        try:
            out[s] = np.linalg.inv(H)[:6, :6]
        except np.linalg.LinAlgError:
            missing.setdefault("singular information block", []).append(s)
    for why, ss in missing.items():
        more = f", ... ({len(ss) - 5} more)" if len(ss) > 5 else ""
        skipped.append(f"{len(ss)} stamp covariances skipped ({why}): " + ", ".join(map(str, ss[:5])) + more)
    return out


def rig_covariances(out: Any, graph: Any, result: Any, prob: Any, step: Any = None) -> None:
    """Fill ``out.tag_cov``, ``out.extrinsic_cov``, ``out.rig_cov`` and ``out.moving_cov`` (the other
    moving bodies' ``map_T_body`` per stamp, body frame) of a RigResult (see the module
    docstring). ``step``: the
    solver's :class:`~vispose.tagslam.newton.NewtonStep`, so that the marginals go the way the
    steps went (exact also where it damped loose directions)."""
    from gtsam.symbol_shorthand import E, P

    tags = [t for t in sorted({*out.state.map_T_tag, *out.state.body_T_tag}) if result.exists(P(t))]
    cams = [c for c in sorted(prob.free) if result.exists(E(c))]
    moving = {ks: moving_keys(*ks)[0] for ks in sorted(out.state.map_T_moving)}
    moving = {ks: key for ks, key in moving.items() if result.exists(key)}
    keys = [P(t) for t in tags] + [E(c) for c in cams] + list(moving.values())
    names = {**{P(t): f"tag {t}" for t in tags}, **{E(c): f"camera {c} extrinsics" for c in cams}}
    names.update({key: f"{prob.moving[k]} at stamp {s}" for (k, s), key in moving.items()})
    covs = _rig_marginals(graph, result, step, keys, names, out.covariance_skipped)
    out.moving_cov.update({ks: covs[key] for ks, key in moving.items() if key in covs})
    for t in tags:
        if P(t) in covs:
            ad = result.atPose3(P(t)).AdjointMap()
            out.tag_cov[t] = ad @ covs[P(t)] @ ad.T
    for c in cams:
        if E(c) in covs:
            out.extrinsic_cov[c] = covs[E(c)]
    out.rig_cov.update(_stamp_blocks(graph, result, sorted(out.state.map_T_rig), out.covariance_skipped))


def _rig_marginals(
    graph: Any, result: Any, step: Any, keys: list[int], names: dict[int, str], skipped: list[str]
) -> dict[int, np.ndarray]:
    """The marginal covariances of ``keys``; where the joint query fails (a RuntimeError, or an
    IndexError: a key GTSAM's Bayes tree does not hold) each key is asked alone, and each one that
    still fails is appended to ``skipped`` with its reason: one bad variable costs its own
    covariance, not every covariance."""
    import gtsam

    if step is None:
        try:
            marg = gtsam.Marginals(graph, result)
        except RuntimeError as exc:  # the factorization itself: no variable gets a marginal
            skipped.append(f"{len(keys)} tag/extrinsic covariances skipped: {first_line(exc)}")
            return {}
        covs: dict[int, np.ndarray] = {}
        for k in keys:
            try:
                covs[k] = np.asarray(marg.marginalCovariance(k))
            except (RuntimeError, IndexError) as exc:
                skipped.append(f"{names[k]} covariance skipped: {first_line(exc)}")
        return covs
    try:
        return dict(step.marginal_covariances(graph, result, keys))
    except (RuntimeError, IndexError):
        pass
    covs = {}
    for k in keys:  # one elimination per key, only on this failure path
        try:
            covs.update(step.marginal_covariances(graph, result, [k]))
        except (RuntimeError, IndexError) as exc:
            skipped.append(f"{names[k]} covariance skipped: {first_line(exc)}")
    return covs


__all__ = ["add_covariances", "first_line", "is_pose", "rig_covariances", "whitened_jacobian"]
