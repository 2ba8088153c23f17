"""vispose/tagslam/stamp_cov.py's per-stamp marginals where factors tie stamps: equal to
``gtsam.Marginals``' per-key queries, on a toy graph whose ties skip stamps (groups of several
stamps), on a solved bag with odometry, and on the image folder's smooth-motion prior."""

from __future__ import annotations

from pathlib import Path
from unittest import mock

import gtsam
import numpy as np
import pytest
import tagslam_fixtures as F
from gtsam.symbol_shorthand import P, X, Y
from test_bag_odometry_sigma import scene_files, write_odometry_scene
from test_tagslam_graph import _scene

from vispose.tagslam import stamp_cov
from vispose.tagslam.graph import GraphOptions, solve_graph
from vispose.tagslam.init import initialize
from vispose.tagslam.problem import NCAM
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.stamp_cov import stamp_marginals


def _pose(rng: np.random.Generator, scale: float = 1.0) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 0.3 * scale, 3)), rng.normal(0, scale, 3))


def toy_graph(seed: int = 0) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values, list[int]]:
    """Stamps 0-11 (``x``, stamps 3-5 also a camera ``y``) seeing map poses ``p0..p3`` (p0 with a
    prior); ties: consecutive stamps 0-5, 0-2 and 2-5 besides (skipping stamps), 8-9; stamps 6, 7,
    10, 11 untied."""
    rng = np.random.default_rng(seed)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.r_[np.full(3, 0.02), np.full(3, 0.05)])
    for m in range(4):
        values.insert(P(m), _pose(rng))
    graph.add(gtsam.PriorFactorPose3(P(0), values.atPose3(P(0)), gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
    stamps = list(range(12))
    for s in stamps:
        values.insert(X(s), _pose(rng))
        for m in {s % 4, (s + 1) % 4}:
            graph.add(gtsam.BetweenFactorPose3(X(s), P(m), _pose(rng, 0.1), noise))
        if 3 <= s <= 5:
            values.insert(Y(NCAM * s + 1), _pose(rng))
            graph.add(gtsam.BetweenFactorPose3(X(s), Y(NCAM * s + 1), _pose(rng, 0.1), noise))
            graph.add(gtsam.BetweenFactorPose3(Y(NCAM * s + 1), P(2), _pose(rng, 0.1), noise))
    for a, b in [(0, 1), (1, 2), (2, 3), (3, 4), (4, 5), (0, 2), (2, 5), (8, 9)]:
        graph.add(gtsam.BetweenFactorPose3(X(a), X(b), _pose(rng, 0.1), noise))
    return graph, values, stamps


def _assert_marginals(graph, values, stamps, rtol=1e-6, own_schur=False) -> dict[int, np.ndarray]:
    marg = gtsam.Marginals(graph, values)
    got, given, missing = stamp_marginals(graph, values, stamps, None if own_schur else marg)
    assert not given and not missing
    for s in stamps:
        np.testing.assert_allclose(got[s], marg.marginalCovariance(X(s)), rtol=rtol, atol=1e-12)
    return got


def test_runs_group_the_stamps_so_that_every_tie_joins_neighbouring_groups() -> None:
    pairs = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [4, 5], [0, 2], [2, 5], [8, 9]])
    assert stamp_cov._runs(12, np.concatenate([pairs, pairs[:, ::-1]])) == [
        [(0, 0), (1, 2), (3, 5)],
        [(8, 8), (9, 9)],
    ]


@pytest.mark.parametrize("sparse_share", [4, 0])
def test_tied_stamps_get_gtsams_exact_marginals(sparse_share: int) -> None:
    graph, values, stamps = toy_graph()
    with mock.patch.object(stamp_cov, "_SPARSE_SHARE", sparse_share):  # 0: every stamp's S gathered
        _assert_marginals(graph, values, stamps)


def test_without_gtsams_marginals_the_map_share_comes_from_the_information_matrix() -> None:
    """The solver's damped case (no gtsam.Marginals): S from the Schur complement of the stamps."""
    graph, values, stamps = toy_graph(1)
    _assert_marginals(graph, values, stamps, own_schur=True)
    for limit in ("MAX_MAP_DIMS", "_CHUNK_NUMBERS"):  # refused: the covariance given the map, said
        with mock.patch.object(stamp_cov, limit, 6):
            got, given, _ = stamp_marginals(graph, values, stamps, None)
        assert list(given) == ["no joint marginal of the map"] and sorted(got) == stamps


def test_too_wide_a_run_gets_the_lower_bound_and_says_so() -> None:
    graph, values, stamps = toy_graph()
    marg = gtsam.Marginals(graph, values)
    with mock.patch.object(stamp_cov, "MAX_GROUP_DIMS", 12):  # the group (3, 5) holds 24 dimensions
        got, given, missing = stamp_marginals(graph, values, stamps, marg)
    assert not missing and list(given.values()) == [[0, 1, 2, 3, 4, 5]]
    for s in stamps:
        exact = np.asarray(marg.marginalCovariance(X(s)))
        if s <= 5:  # given everything else: never wider than the truth in any direction
            assert np.linalg.eigvalsh(exact - got[s]).min() > -1e-12
            assert np.trace(got[s]) < 0.9 * np.trace(exact)
        else:
            np.testing.assert_allclose(got[s], exact, rtol=1e-6, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("own_schur", [False, True])
def test_a_bag_with_odometry_gets_exact_stamp_marginals(tmp_path: Path, own_schur: bool) -> None:
    folder = tmp_path / "p"
    write_odometry_scene(folder, 0, n=30)
    run = run_tagslam_bag(*scene_files(folder), None, BagOptions(covariances=False))
    res = run.result
    assert "odometry: 30 messages on /rig/odom" in run.summary()
    _assert_marginals(res.graph, res.optimum, sorted(res.state.map_T_rig), rtol=1e-5, own_schur=own_schur)


def test_the_folders_smooth_motion_prior_gets_exact_frame_marginals() -> None:
    cam = F.small_camera(0.3)
    tags, cams, obs = _scene(cam)
    init = initialize(obs, {0: tags[0]}, cam)
    known = {0: (tags[0], np.full(3, 1e-6), np.full(3, 1e-6))}
    args = (obs, cam, init.world_T_cam, init.world_T_tag, known)
    smooth = solve_graph(*args, GraphOptions(motion_sigmas=(0.05, 0.05)))
    ref = solve_graph(*args, GraphOptions(motion_sigmas=(0.05, 0.05), covariance_method="marginals"))
    assert len(smooth.cam_cov) == len(cams)
    for f in smooth.cam_cov:
        np.testing.assert_allclose(smooth.cam_cov[f], ref.cam_cov[f], rtol=1e-5, atol=1e-14)
