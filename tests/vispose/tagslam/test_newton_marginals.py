"""newton.joint_marginals: the marginal covariances of several poses from one partial elimination
equal GTSAM's per-key Bayes-tree marginals, through every path of NewtonStep."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from vispose.transforms import invert_T, make_T, rotvec_to_matrix

gtsam = pytest.importorskip("gtsam")


def _chain() -> tuple[Any, Any, list[int]]:
    """Six poses: a loose prior on the first, odometry between neighbours, a loop closure."""
    from gtsam.symbol_shorthand import X

    from vispose.tagslam.factors import pose3

    rng = np.random.default_rng(4)
    truth = [make_T(rotvec_to_matrix(rng.normal(0, 0.3, 3)), rng.normal(0, 1, 3)) for _ in range(6)]
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(X(0), pose3(truth[0]), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    for a, b in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (5, 1)]:
        sig = gtsam.noiseModel.Diagonal.Sigmas(rng.uniform(0.01, 0.05, 6))
        graph.add(gtsam.BetweenFactorPose3(X(a), X(b), pose3(invert_T(truth[a]) @ truth[b]), sig))
    for a, T in enumerate(truth):
        values.insert(X(a), pose3(T @ make_T(rotvec_to_matrix(rng.normal(0, 0.02, 3)), rng.normal(0, 0.02, 3))))
    return graph, values, [X(5), X(2), X(3)]


def test_joint_marginals_equal_the_bayes_tree_per_key() -> None:
    from vispose.tagslam.newton import NewtonStep, joint_marginals

    graph, values, keys = _chain()
    marg = gtsam.Marginals(graph, values)
    want = {k: np.asarray(marg.marginalCovariance(k)) for k in keys}
    got = joint_marginals(graph.linearize(values), values, keys, [])
    assert got is not None and set(got) == set(keys)
    for k in keys:
        assert np.allclose(got[k], want[k], rtol=1e-8, atol=1e-12)
    for active, qr in ((False, False), (True, False), (True, True)):  # plain, damped, QR steps
        step = NewtonStep(graph, [(keys[1], [0, 1, 2])])
        step.active, step.qr = active, qr
        covs = step.marginal_covariances(graph, values, keys)
        for k in keys:
            assert np.allclose(covs[k], want[k], rtol=1e-6, atol=1e-12)


def test_joint_marginals_refuse_what_they_cannot_do(monkeypatch: pytest.MonkeyPatch) -> None:
    """Over MAX_JOINT_DIMS, a repeated or absent key: None, and marginal_covariances asks the Bayes
    tree per key instead (same numbers)."""
    from gtsam.symbol_shorthand import X

    from vispose.tagslam import newton

    graph, values, keys = _chain()
    lin = graph.linearize(values)
    assert newton.joint_marginals(lin, values, [keys[0], keys[0]], []) is None
    assert newton.joint_marginals(lin, values, [X(99)], []) is None
    want = newton.NewtonStep(graph).marginal_covariances(graph, values, keys)
    monkeypatch.setattr(newton, "MAX_JOINT_DIMS", 12)
    assert newton.joint_marginals(lin, values, keys, []) is None
    per_key = newton.NewtonStep(graph).marginal_covariances(graph, values, keys)
    for k in keys:
        assert np.allclose(per_key[k], want[k], rtol=1e-8, atol=1e-12)
