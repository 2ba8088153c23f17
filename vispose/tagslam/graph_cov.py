"""Marginal covariances of a solved image-folder graph (:mod:`vispose.tagslam.graph`), and
what GTSAM's "indeterminant system" errors name (shared with :mod:`vispose.tagslam.rig_graph`).

Tag covariances are those of ``world_T_tag`` in the tag frame, camera covariances those of
``world_T_cam`` in the camera frame (rotation first), scaled by the a-posteriori variance factor.
"""

from __future__ import annotations

import re
from typing import Any

import numpy as np

_KEY_RE = re.compile(r"Symbol:\s*([a-zA-Z])(\d+)")


def indeterminate(exc: RuntimeError) -> tuple[str, int] | None:
    """What GTSAM's "indeterminant system" error names: ``("frame", index)`` for a camera key
    (``x``), ``("tag", id)`` for a tag pose or corner key (``p``, ``w``, ``l``); None when the
    error names no variable of ours."""
    m = _KEY_RE.search(str(exc))
    if m is None:
        return None
    sym, idx = m.group(1), int(m.group(2))
    if sym == "x":
        return "frame", idx
    if sym in ("p", "w", "l"):
        return "tag", idx if sym == "p" else idx // 4
    return None


def add_covariances(out: Any, graph: Any, result: Any, obs: Any, opt: Any) -> None:
    """The a-posteriori variance factor and the pose covariances of a solved graph into ``out``
    (a :class:`~vispose.tagslam.graph.GraphResult`; ``opt`` its ``GraphOptions``); variables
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
            v2.insert(k, values.atPose3(k) if gtsam.Symbol(k).chr() in (ord("x"), ord("p")) else values.atPoint3(k))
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
    # columns of the whitened sparse Jacobian: variables in sorted key order, 6 (Pose3) or 3 (Point3) each
    from scipy import sparse

    gfg = graph.linearize(result)
    trip = np.asarray(gfg.sparseJacobian_())
    keys = sorted(int(k) for k in result.keys())
    dims = [6 if gtsam.Symbol(k).chr() in (ord("x"), ord("p")) else 3 for k in keys]
    start = dict(zip(keys, np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.int64)))
    rows, cols, vals = trip[0].astype(np.int64) - 1, trip[1].astype(np.int64) - 1, trip[2]
    n_cols = int(sum(dims))
    keep = cols < n_cols  # the last column is the right-hand side
    J = sparse.csc_matrix((vals[keep], (rows[keep], cols[keep])), shape=(int(rows.max()) + 1, n_cols))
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


__all__ = ["add_covariances", "indeterminate"]
