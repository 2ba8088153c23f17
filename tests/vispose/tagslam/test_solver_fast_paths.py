"""The tag-SLAM solver's cheaper paths give the answers of the slower ones: newton.joint_marginals
(several poses' marginal covariances from one partial elimination) equals GTSAM's per-key
Bayes-tree marginals through every path of NewtonStep; optimize's stop_below; init's median."""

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

    def refused(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("Indeterminant linear system detected while working near variable 1")

    monkeypatch.setattr(newton, "joint_marginals", refused)  # an elimination refused: per key
    after = newton.NewtonStep(graph).marginal_covariances(graph, values, keys)
    for k in keys:
        assert np.allclose(after[k], want[k], rtol=1e-8, atol=1e-12)


def test_optimize_stops_at_the_first_iterate_below_the_bound() -> None:
    """stop_below: the first Gauss-Newton iterate whose error is below it, never one above it;
    the optimum's error is at most that iterate's (what subgraph_error relies on)."""
    from vispose.tagslam.newton import optimize

    graph, values, _ = _chain()
    full, iters_full, start = optimize(graph, values, relative_tol=1e-12)
    errors = []
    current = values
    for _ in range(iters_full):  # the driver's iterates, one by one
        current = current.retract(graph.linearize(current).optimize())
        errors.append(graph.error(current))
    bound = 0.5 * (errors[0] + errors[1]) if errors[1] < errors[0] else errors[0] * 1.01
    early, iters, start2 = optimize(graph, values, relative_tol=1e-12, stop_below=bound)
    assert start2 == start and graph.error(early) < bound and iters < iters_full
    assert iters == next(i for i, e in enumerate(errors, 1) if e < bound)
    assert graph.error(full) <= graph.error(early)
    same, iters_same, _ = optimize(graph, values, relative_tol=1e-12, stop_below=-np.inf)
    assert iters_same == iters_full and graph.error(same) == graph.error(full)


def test_init_median_is_nanmedian_bit_for_bit() -> None:
    """init._median_of (pose_frames' ambiguity medians) equals np.nanmedian of the masked array,
    odd and even counts, rows with nothing valid (nan)."""
    import warnings

    from vispose.tagslam.init import _median_of

    rng = np.random.default_rng(5)
    for shape in [(40, 9, 7), (25, 6), (3, 1), (6, 4, 8)]:
        values, valid = rng.uniform(0, 10, shape), rng.random(shape) < 0.6
        valid[0] = False
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            want = np.nanmedian(np.where(valid, values, np.nan), axis=-1)
        got = _median_of(values, valid)
        assert np.array_equal(np.isnan(got), np.isnan(want))
        assert np.array_equal(got[~np.isnan(got)], want[~np.isnan(want)])


def test_points_rms_is_corner_rms_of_the_same_corners() -> None:
    """geometry.points_rms on corners moved into the camera frame equals corner_rms on the poses
    (pose_frames scores its candidates that way), a corner behind the camera scoring invalid."""
    from vispose.camera import KannalaBrandt
    from vispose.tagslam.geometry import corner_rms, points_rms
    from vispose.tagslam.tag_model import tag_corners_tag

    cam = KannalaBrandt(640, 480, 300.0, 300.0, 320.0, 240.0, (0.01, -0.002, 0.0, 0.0))
    rng = np.random.default_rng(6)
    T = np.stack([make_T(rotvec_to_matrix(rng.normal(0, 0.4, 3)), [*rng.normal(0, 0.2, 2), 1.0]) for _ in range(12)])
    T[3, 2, 3] = -1.0  # behind the camera
    size = rng.uniform(0.05, 0.2, 12)
    uv = rng.uniform(0, 480, (12, 4, 2))
    pts = (tag_corners_tag(1.0)[None] * size[:, None, None]) @ np.swapaxes(T[:, :3, :3], 1, 2) + T[:, None, :3, 3]
    want = corner_rms(cam, T, size, uv)
    got = points_rms(cam, pts, uv)
    assert np.allclose(got, want, rtol=1e-12) and got[3] == 1e6
