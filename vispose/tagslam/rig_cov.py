"""Covariances of a solved rig graph (:mod:`vispose.tagslam.rig_graph`): what the reports need.

* tags (``p``) and estimated extrinsics (``e``): exact marginals, one ``gtsam.Marginals``
  factorization and one query per variable (tens of them);
* rig poses (``x``): the covariance of each stamp's pose *given the map* (tags, bodies,
  extrinsics), from that stamp's own block of the information matrix (its ``x`` and the ``y`` of
  its estimated cameras, eliminated together). It is a lower bound on the marginal (the map's own
  uncertainty is left out) and costs one small inverse per stamp instead of one Bayes-tree query
  per stamp (30 s for 3,000 stamps).

Tag covariances are turned from ``tag_T_map`` into ``map_T_tag`` in the tag frame (rotation first).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _stamp_blocks(graph: Any, result: Any, stamps: list[int]) -> dict[int, np.ndarray]:
    """Per stamp, the 6x6 covariance of ``x(s)`` given every variable outside the stamp."""
    import gtsam
    from scipy import sparse

    keys = sorted(int(k) for k in result.keys())
    dims = [6 if _is_pose(k) else 3 for k in keys]
    start = dict(zip(keys, np.concatenate([[0], np.cumsum(dims)[:-1]]).astype(np.int64)))
    trip = np.asarray(graph.linearize(result).sparseJacobian_())
    rows, cols, vals = trip[0].astype(np.int64) - 1, trip[1].astype(np.int64) - 1, trip[2]
    n = int(sum(dims))
    keep = cols < n  # the last column is the right-hand side
    J = sparse.csc_matrix((vals[keep], (rows[keep], cols[keep])), shape=(int(rows.max()) + 1, n))
    per_stamp: dict[int, list[int]] = {}
    for k in keys:
        sym = gtsam.Symbol(k)
        if chr(sym.chr()) == "x":
            per_stamp.setdefault(int(sym.index()), []).insert(0, k)
        elif chr(sym.chr()) == "y":
            per_stamp.setdefault(int(sym.index()) // 16, []).append(k)
    out = {}
    for s in stamps:
        ks = per_stamp.get(s)
        if not ks:
            continue
        idx = np.concatenate([start[k] + np.arange(6) for k in ks])
        Js = J[:, idx]
        H = (Js.T @ Js).toarray()
        try:
            out[s] = np.linalg.inv(H)[:6, :6]
        except np.linalg.LinAlgError:
            continue
    return out


def _is_pose(key: int) -> bool:
    import gtsam

    return chr(gtsam.Symbol(key).chr()) in "xypeb"


def rig_covariances(out: Any, graph: Any, result: Any, prob: Any, step: Any = None) -> None:
    """Fill ``out.tag_cov``, ``out.extrinsic_cov`` and ``out.rig_cov`` (a RigResult). ``step``: the
    solver's :class:`~vispose.tagslam.newton.NewtonStep`, so that the marginals go the way the
    steps went (exact also where it damped loose directions)."""
    import gtsam
    from gtsam.symbol_shorthand import E, P

    tags = [t for t in sorted(out.state.map_T_tag) if result.exists(P(t))]
    cams = [c for c in sorted(prob.free) if result.exists(E(c))]
    keys = [P(t) for t in tags] + [E(c) for c in cams]
    try:
        if step is None:
            marg = gtsam.Marginals(graph, result)
            covs = {k: np.asarray(marg.marginalCovariance(k)) for k in keys}
        else:
            covs = step.marginal_covariances(graph, result, keys)
    except (RuntimeError, IndexError) as exc:  # IndexError: a key GTSAM's Bayes tree does not hold
        out.unconstrained.append(f"covariances skipped: {str(exc).splitlines()[0][:80]}")
        return
    for t in tags:
        ad = result.atPose3(P(t)).AdjointMap()
        out.tag_cov[t] = ad @ covs[P(t)] @ ad.T
    for c in cams:
        out.extrinsic_cov[c] = covs[E(c)]
    out.rig_cov.update(_stamp_blocks(graph, result, sorted(out.state.map_T_rig)))


__all__ = ["rig_covariances"]
