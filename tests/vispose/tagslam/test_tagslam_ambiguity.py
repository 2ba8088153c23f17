"""Honest per-frame sigmas where a pose rests on one tag (issue #26 §2, vispose/tagslam/ambiguity.py).

The scene (tests/fixtures/ambiguity_fixtures.py): about a fifth of 80 independent frames see a
single tag. Without the mixture the single-tag frames had their true position error within
2 sigma on 55-84 % per seed over seeds 0-7, 70 % pooled (some sit 0.5-1.7 m off, on the other
IPPE minimum, with a sigma of 6-16 cm); with it 92-100 %, 98 % pooled; the frames with several
tags 99.6 % both ways (bench/tagslam_sigma_bench.py).
"""

from __future__ import annotations

import numpy as np
import pytest
from ambiguity_fixtures import CAMERA, SIZE, solve_scene
from tagslam_fixtures import look_at

from vispose.tagslam.ambiguity import Alternatives, batch_alternatives, inflated_covariance, mixture_weights, offsets
from vispose.tagslam.detect import RawDetection
from vispose.tagslam.observations import build_observations
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T, make_T, rotvec_to_matrix


@pytest.mark.parametrize("seed", [0, 2])
def test_true_error_within_two_sigma_on_90_percent_single_tag_frames_included(seed) -> None:
    cov = solve_scene(seed)
    single = cov.n_tags == 1
    assert single.sum() >= 10 and (~single).sum() >= 40  # the scene is what it says
    assert len(cov.n_tags) >= 0.9 * cov.frames_with_tags  # posed, not dropped to look honest
    assert cov.within(2.0, single=True) >= 0.9
    assert cov.within(2.0) >= 0.9
    assert np.median(cov.ratio[~single]) > 0.3  # the frames with several tags keep their sigma


def test_without_the_mixture_single_tag_frames_are_overconfident() -> None:
    """The measurement the fix answers (and the proof the test above can fail)."""
    cov = solve_scene(1, mixture=False)
    assert cov.within(2.0, single=True) < 0.8
    assert cov.within(2.0, single=False) >= 0.95


def _head_on(distance: float, noise_px: float, seed: int):
    """One tag seen nearly head-on from ``distance`` (m): its corners, both IPPE solutions."""
    rng = np.random.default_rng(seed)
    world_T_tag = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 0.0])
    world_T_cam = look_at(np.array([0.02, -0.03, distance]), np.zeros(3))
    M = invert_T(world_T_cam) @ world_T_tag
    uv = CAMERA.project(tag_corners_tag(SIZE) @ M[:3, :3].T + M[:3, 3]) + rng.normal(0, noise_px, (4, 2))
    obs, bad = build_observations([[RawDetection(0, 0, 50.0, uv)]], {0: SIZE}, CAMERA)
    assert bad == 0
    return world_T_tag, obs


def _one_frame(*arrays: np.ndarray) -> Alternatives:
    """:func:`batch_alternatives` of one frame: its arrays each given a leading axis of 1."""
    return batch_alternatives(CAMERA, *(np.asarray(a)[None] for a in arrays))[0]


def test_a_lone_tag_seen_head_on_has_its_other_minimum() -> None:
    world_T_tag, obs = _head_on(1.0, 0.5, seed=1)
    best = world_T_tag @ invert_T(obs.ippe[0, 0])
    alt = _one_frame(
        best,
        world_T_tag[None],
        obs.ippe[:1],
        np.isfinite(obs.ippe_rms[:1]),
        obs.size[:1],
        obs.corners_uv[:1],
        np.ones((1, 4)),
    )
    assert len(alt.sq) == 1  # the other IPPE branch, refined, is a distinct minimum
    d = offsets(best, alt.world_T_rig)[0]
    assert np.linalg.norm(d[:3]) > np.radians(2.0) and np.linalg.norm(d[3:]) > 0.01
    cov = np.eye(6) * 1e-6
    wide = inflated_covariance(cov, best, alt, 0.5)
    w = mixture_weights(alt.sq_solved, alt.sq, 0.5)[0]
    assert 0.05 < w < 0.95  # head-on at 1 m, both fit within the noise
    np.testing.assert_allclose(wide - cov, w * np.outer(d, d), atol=1e-12)


def test_several_tags_leave_no_alternative() -> None:
    world_T_tag, _ = _head_on(1.0, 0.5, seed=1)
    tags = [world_T_tag @ make_T(rotvec_to_matrix([0, 0, 0.3 * k]), [0.25 * k - 0.25, 0.1 * k, 0]) for k in range(3)]
    world_T_cam = look_at(np.array([0.05, 0.02, 0.9]), np.zeros(3))
    rng = np.random.default_rng(3)
    dets = []
    for k, W in enumerate(tags):
        M = invert_T(world_T_cam) @ W
        uv = CAMERA.project(tag_corners_tag(SIZE) @ M[:3, :3].T + M[:3, 3]) + rng.normal(0, 0.5, (4, 2))
        dets.append(RawDetection(k, 0, 50.0, uv))
    obs, _ = build_observations([dets], dict.fromkeys(range(3), SIZE), CAMERA)
    W = np.stack(tags)
    alt = _one_frame(world_T_cam, W, obs.ippe, np.isfinite(obs.ippe_rms), obs.size, obs.corners_uv, np.ones((3, 4)))
    assert len(alt.sq) == 0
    np.testing.assert_array_equal(inflated_covariance(np.eye(6), world_T_cam, alt, 0.5), np.eye(6))


def test_mixture_weights() -> None:
    assert mixture_weights(10.0, np.zeros(0), 1.0).size == 0
    np.testing.assert_allclose(mixture_weights(10.0, np.array([10.0]), 1.0), [0.5])
    np.testing.assert_allclose(mixture_weights(10.0, np.array([10.0, 10.0]), 1.0), [1 / 3, 1 / 3])
    assert mixture_weights(0.0, np.array([200.0]), 1.0)[0] < 1e-40  # a fit far worse: no weight
    assert mixture_weights(200.0, np.array([0.0]), 1.0)[0] == pytest.approx(1.0)  # far better: nearly all


def test_link_chi2_is_the_links_whitened_error_at_the_alternative() -> None:
    """:func:`link_chi2`: twice GTSAM's error of the factors tying ``x(1)`` to other ``x`` (and its
    prior) at the alternative, over the optimum's; a factor joining other variables is left out."""
    import gtsam
    from gtsam.symbol_shorthand import L, X

    from vispose.tagslam.ambiguity import link_chi2

    sigma = 0.01
    noise = gtsam.noiseModel.Isotropic.Sigma(6, sigma)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.BetweenFactorPose3(X(0), X(1), gtsam.Pose3(), noise))
    graph.add(gtsam.BetweenFactorPose3(X(1), X(2), gtsam.Pose3(), noise))
    graph.add(gtsam.PriorFactorPose3(X(1), gtsam.Pose3(), noise))
    graph.add(gtsam.PriorFactorPoint3(L(0), np.zeros(3), gtsam.noiseModel.Isotropic.Sigma(3, 1e-9)))
    graph.add(gtsam.BetweenFactorPose3(X(1), L(0), gtsam.Pose3(), noise))  # not a link: another kind
    optimum = gtsam.Values()
    for k in (X(0), X(1), X(2)):
        optimum.insert(k, gtsam.Pose3())
    optimum.insert(L(0), gtsam.Pose3())
    alt = np.stack([make_T(rotvec_to_matrix([0.0, 0.0, 0.2]), [0.0, 0.0, 0.0]), make_T(np.eye(3), [0.03, 0.0, 0.0])])
    chi = link_chi2(graph, optimum, [X(1), X(5)], [alt, alt])
    # three factors (two links, the prior) each off by the same offset: 3 |d / sigma|^2
    expected = [3 * (0.2 / sigma) ** 2, 3 * (0.03 / sigma) ** 2]
    np.testing.assert_allclose(chi[0], expected, rtol=1e-9)
    np.testing.assert_array_equal(chi[1], [0.0, 0.0])  # a key the graph does not hold


def test_an_alternative_its_links_rule_out_gets_no_weight() -> None:
    """:func:`mixture_weights` with the links' chi^2: an alternative whose corners fit as well as
    the solved pose's keeps half the weight alone, ~0 where the links add 200."""
    np.testing.assert_allclose(mixture_weights(10.0, np.array([10.0]), 1.0, np.array([0.0])), [0.5])
    assert mixture_weights(10.0, np.array([10.0]), 1.0, np.array([200.0]))[0] < 1e-40
    cov = np.eye(6) * 1e-4
    alt = Alternatives(make_T(rotvec_to_matrix([0.3, 0.0, 0.0]), [0.2, 0.0, 0.0])[None], np.array([10.0]), 10.0)
    assert np.trace(inflated_covariance(cov, np.eye(4), alt, 1.0)) > 0.01  # corners alone: widened
    ruled_out = Alternatives(alt.world_T_rig, alt.sq, alt.sq_solved, np.array([200.0]))
    np.testing.assert_allclose(inflated_covariance(cov, np.eye(4), ruled_out, 1.0), cov, atol=1e-30)


def test_the_smooth_motion_prior_rules_out_the_other_minimum_of_single_tag_frames() -> None:
    """The image folder with its smooth-motion prior (5 cm / 0.05 rad a frame) along a loop: the
    single-tag frames' other minima are scored by the prior's links too and keep ~their exact
    marginal (measured, seeds 0-2: sigma / marginal median 1.000-1.002, max 1.05-1.09; scored on
    their corners alone max 6-13), the true error within 2 sigma on every frame."""
    r = {
        m: solve_scene(0, mixture=m != "none", motion_sigmas=(0.05, 0.05), links=m != "corners")
        for m in ("links", "none", "corners")
    }
    one = r["none"].n_tags == 1
    assert one.sum() >= 10
    assert (r["corners"].sigma_m[one] / r["none"].sigma_m[one]).max() > 3  # minima to rule out
    ratio = r["links"].sigma_m[one] / r["none"].sigma_m[one]
    assert np.median(ratio) == pytest.approx(1.0, abs=0.02) and ratio.max() < 1.2, ratio
    assert r["links"].within(2.0) >= 0.9 and r["links"].within(2.0, single=True) >= 0.9
