"""Geometry helpers, initialisation and the GTSAM graph on projected (exact + noise) corners."""

from __future__ import annotations

import numpy as np
import pytest
import tagslam_fixtures as F

from vispose.camera import Pinhole
from vispose.tagslam.detect import RawDetection
from vispose.tagslam.geometry import ippe_solutions, normalized_image_points, refine_camera_poses
from vispose.tagslam.graph import GraphOptions, solve_graph
from vispose.tagslam.init import initialize
from vispose.tagslam.observations import build_observations
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix

SIZE = 0.1


def _scene(camera, n_frames=24, n_tags=4, noise=0.2, seed=0):
    rng = np.random.default_rng(seed)
    tags = {t.tag_id: t.world_T_tag for t in F.tag_grid(list(range(n_tags)), SIZE, 0.3, 2, seed=seed)}
    cams = F.orbit(n_frames, 0.3, 0.6, 0.05, seed=seed)
    per_frame = []
    for T in cams:
        dets = []
        for t, W in tags.items():
            M = invert_T(T) @ W
            pts = tag_corners_tag(SIZE) @ M[:3, :3].T + M[:3, 3]
            uv, ok = camera.project_valid(pts)
            if np.all(ok) and np.all(camera.in_image(uv)) and np.all(pts[:, 2] > 0.1):
                dets.append(RawDetection(t, 0, 50.0, uv + rng.normal(0, noise, uv.shape)))
        per_frame.append(dets)
    obs, dropped = build_observations(per_frame, dict.fromkeys(tags, SIZE), camera)
    assert dropped == 0
    return tags, cams, obs


@pytest.mark.parametrize(
    "camera",
    [F.small_camera(0.3), Pinhole.create(640, 480, 300.0, 300.0, 319.5, 239.5, d=(0.05, -0.02, 0.001, 0.0, 0.0))],
)
def test_normalized_points_round_trip(camera):
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), np.ones(50)])
    uv = camera.project(pts)
    xy, ok = normalized_image_points(camera, uv)
    assert ok.all()
    np.testing.assert_allclose(xy, pts[:, :2], atol=1e-9)


def test_normalized_points_beyond_the_field_are_invalid():
    cam = F.small_camera(0.3)
    uv = cam.project(np.array([[np.sin(np.radians(91.0)), 0.0, np.cos(np.radians(91.0))]]))
    assert not normalized_image_points(cam, uv)[1][0]


def test_ippe_keeps_both_solutions():
    cam_T_tag = make_T(rotvec_to_matrix([0.3, -0.2, 0.1]), [0.05, -0.02, 0.6])
    pts = tag_corners_tag(SIZE) @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]
    sols = ippe_solutions(pts[:, :2] / pts[:, 2:], SIZE)
    assert len(sols) == 2
    best = min(sols, key=lambda T: np.linalg.norm(T[:3, 3] - cam_T_tag[:3, 3]))
    np.testing.assert_allclose(best, cam_T_tag, atol=1e-9)
    assert rotation_angle(sols[0][:3, :3], sols[1][:3, :3]) > np.radians(5)


def test_refine_camera_poses_batch():
    cam = F.small_camera(0.3)
    rng = np.random.default_rng(2)
    truth = np.stack(F.orbit(5, 0.3, 0.6, seed=2))
    pts = rng.uniform(-0.3, 0.3, (5, 12, 3)) * [1, 1, 0]
    uv = np.stack([cam.project((pts[i] - truth[i, :3, 3]) @ truth[i, :3, :3]) for i in range(5)])
    start = truth.copy()
    start[:, :3, 3] += rng.normal(0, 0.01, (5, 3))
    start[:, :3, :3] = rotvec_to_matrix(rng.normal(0, 0.02, (5, 3))) @ start[:, :3, :3]
    out = refine_camera_poses(cam, start, pts, uv, np.ones((5, 12)))
    np.testing.assert_allclose(out, truth, atol=1e-6)


def test_gauss_newton_steps_are_the_se3_of_vispose_transforms():
    """The steps of refine_pose / refine_camera_poses: Rodrigues' rotation (the closed form of
    vispose.transforms.rotvec_to_matrix), the translation added; a non-finite twist gives a NaN
    step (the caller rejects the pose) rather than an error."""
    from vispose.tagslam.geometry import _step_T

    twists = np.random.default_rng(4).normal(0, 0.3, (50, 6))
    twists[0] = 0.0
    twists[1, :3] = [1e-9, 0, 0]
    out = _step_T(twists)
    for xi, T in zip(twists, out, strict=True):
        w, theta = xi[:3], np.linalg.norm(xi[:3])
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        a, b = (np.sin(theta) / theta, (1 - np.cos(theta)) / theta**2) if theta > 1e-6 else (1.0, 0.5)
        np.testing.assert_allclose(T[:3, :3], np.eye(3) + a * K + b * (K @ K), atol=1e-15)
        np.testing.assert_array_equal(T[:3, 3], xi[3:])
        np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    bad = twists[:3].copy()
    bad[1, 2] = np.nan
    steps = _step_T(bad)
    assert np.isnan(steps[1, :3]).all() and np.array_equal(steps[[0, 2]], out[[0, 2]])


def test_init_and_graph_accuracy_and_covariances():
    cam = F.small_camera(0.3)
    tags, cams, obs = _scene(cam)
    init = initialize(obs, {0: tags[0]}, cam)
    assert not init.unposed_frames and not init.unmapped_tags and sorted(init.world_T_tag) == sorted(tags)
    known = {0: (tags[0], np.full(3, 1e-6), np.full(3, 1e-6))}
    res = solve_graph(obs, cam, init.world_T_cam, init.world_T_tag, known, GraphOptions())
    pos = [np.linalg.norm(T[:3, 3] - cams[f][:3, 3]) for f, T in res.world_T_cam.items()]
    assert len(pos) == len(cams) and np.median(pos) < 5e-3
    for t, T in res.world_T_tag.items():
        assert np.linalg.norm(T[:3, 3] - tags[t][:3, 3]) < 5e-3
    assert res.used.all() and np.nanmax(res.residuals_px) < 1.5
    # the Schur-complement covariances equal gtsam.Marginals' per-frame queries
    ref = solve_graph(obs, cam, res.world_T_cam, res.world_T_tag, known, GraphOptions(covariance_method="marginals"))
    for f in res.cam_cov:
        np.testing.assert_allclose(res.cam_cov[f], ref.cam_cov[f], rtol=1e-5, atol=1e-14)
    assert 0.01 < res.variance_factor < 0.2  # 0.2 px noise against the 1 px model: ~0.04
    # and the optional smooth-motion prior runs (covariances then come from Marginals)
    smooth = solve_graph(obs, cam, init.world_T_cam, init.world_T_tag, known, GraphOptions(motion_sigmas=(0.05, 0.05)))
    assert len(smooth.cam_cov) == len(cams)


def test_corrupted_corner_is_dropped_alone():
    cam = F.small_camera(0.3)
    tags, _cams, obs = _scene(cam, noise=0.1)
    obs.corners_uv[5, 2] += [12.0, -9.0]
    init = initialize(obs, {0: tags[0]}, cam)
    known = {0: (tags[0], np.full(3, 1e-6), np.full(3, 1e-6))}
    res = solve_graph(obs, cam, init.world_T_cam, init.world_T_tag, known, GraphOptions())
    assert res.used[5] and res.corner_used is not None
    assert not res.corner_used[5, 2] and res.corner_used.sum() == 4 * len(obs) - 1
    whole = solve_graph(obs, cam, init.world_T_cam, init.world_T_tag, known, GraphOptions(drop_single_corners=False))
    assert not whole.used[5] and whole.used.sum() == len(obs) - 1


def test_indeterminate_variables_are_reported_not_fatal():
    """A frame and a tag that only see each other float freely: reported, the rest posed."""
    cam = F.small_camera(0.3)
    tags, cams, obs = _scene(cam, n_frames=12, n_tags=2)
    # frame 0 also sees tag 9, which no other frame sees and whose pose nothing else fixes;
    # frame 0 is moved to see only tag 9
    keep = obs.frame != 0
    lonely = np.flatnonzero(obs.frame == 0)[0]
    obs.tag[lonely] = 9
    keep[lonely] = True
    obs = obs.subset(keep)
    W9 = cams[0] @ invert_T(obs.ippe[obs.frame == 0][0, 0])
    init_cams = {f: cams[f] for f in range(12)}
    init_tags = {**tags, 9: W9}
    known = {0: (tags[0], np.full(3, 1e-6), np.full(3, 1e-6))}
    res = solve_graph(obs, cam, init_cams, init_tags, known, GraphOptions())
    assert 0 not in res.world_T_cam and 9 not in res.world_T_tag
    assert any(r.startswith("frame 0") for r in res.unconstrained)
    assert any(r.startswith("tag 9") for r in res.unconstrained)
    assert set(res.world_T_cam) == set(range(1, 12)) and set(res.cam_cov) == set(range(1, 12))
    pos = [np.linalg.norm(T[:3, 3] - cams[f][:3, 3]) for f, T in res.world_T_cam.items()]
    assert max(pos) < 0.03  # two 0.1 m tags, 0.2 px noise: a coarse scene
