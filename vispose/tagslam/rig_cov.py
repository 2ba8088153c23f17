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


def _stamp_blocks(graph: Any, result: Any, stamps: list[int], skipped: list[str]) -> dict[int, np.ndarray]:
    """Per stamp, the 6x6 covariance of ``x(s)`` given every variable outside the stamp; a stamp
    that gets none is appended to ``skipped`` with its reason."""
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


def _is_pose(key: int) -> bool:
    import gtsam

    return chr(gtsam.Symbol(key).chr()) in "xypeb"


def rig_covariances(out: Any, graph: Any, result: Any, prob: Any, step: Any = None) -> None:
    """Fill ``out.tag_cov``, ``out.extrinsic_cov`` and ``out.rig_cov`` (a RigResult). ``step``: the
    solver's :class:`~vispose.tagslam.newton.NewtonStep`, so that the marginals go the way the
    steps went (exact also where it damped loose directions)."""
    from gtsam.symbol_shorthand import E, P

    tags = [t for t in sorted(out.state.map_T_tag) if result.exists(P(t))]
    cams = [c for c in sorted(prob.free) if result.exists(E(c))]
    keys = [P(t) for t in tags] + [E(c) for c in cams]
    names = {**{P(t): f"tag {t}" for t in tags}, **{E(c): f"camera {c} extrinsics" for c in cams}}
    covs = _marginals(graph, result, step, keys, names, out.unconstrained)
    for t in tags:
        if P(t) in covs:
            ad = result.atPose3(P(t)).AdjointMap()
            out.tag_cov[t] = ad @ covs[P(t)] @ ad.T
    for c in cams:
        if E(c) in covs:
            out.extrinsic_cov[c] = covs[E(c)]
    out.rig_cov.update(_stamp_blocks(graph, result, sorted(out.state.map_T_rig), out.unconstrained))


def _marginals(
    graph: Any, result: Any, step: Any, keys: list[int], names: dict[int, str], skipped: list[str]
) -> dict[int, np.ndarray]:
    """The marginal covariances of ``keys``; where the joint query fails (a RuntimeError, or an
    IndexError: a key GTSAM's Bayes tree does not hold) each key is asked alone, and each one that
    still fails is appended to ``skipped`` with its reason: one bad variable costs its own
    covariance, not every covariance."""
    import gtsam

    def first_line(exc: Exception) -> str:
        return (str(exc).splitlines() or [type(exc).__name__])[0][:80]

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


__all__ = ["rig_covariances"]
