"""A camera rig whose cameras split into two groups that share no tag, one of which never sees the
tag with a known pose (TagSLAM's test_20 in small, ground truth known), and the solver's exact
step where a loose prior leaves the system too ill-conditioned for Cholesky."""

from __future__ import annotations

import numpy as np
import pytest

from vispose.camera import KannalaBrandt
from vispose.tagslam.bodies import known_world_tags
from vispose.tagslam.observations import make_observations
from vispose.tagslam.rig_graph import RigOptions, RigProblem, rig_residuals, solve_rig
from vispose.tagslam.rig_init import initial_state
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.tagslam.tagslam_config import PosePrior
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix

CAMERA = KannalaBrandt(640, 512, 250.0, 250.0, 319.5, 255.5, (-0.01, 0.005, 0.0, 0.0))
SIZE = 0.2


def _facing(direction: list[float]) -> np.ndarray:
    """A rotation whose z axis (the optical axis, or the tag's 'into the face') is ``direction``,
    x along the corridor (+x or -x) and y down (-z of the map)."""
    z = np.asarray(direction, dtype=np.float64)
    y = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


#: two walls of a corridor along x: tags 0-9 on the +y wall (tag 0 has the map pose), 20-29 on -y
TAGS = {
    **{t: make_T(_facing([0, 1, 0]), [0.6 * t - 1.0, 1.5, 0.1 * np.sin(t)]) for t in range(10)},
    **{20 + t: make_T(_facing([0, -1, 0]), [0.6 * t - 0.8, -1.5, 0.1 * np.cos(t)]) for t in range(10)},
}
#: cam0 (the rig frame) and cam3 look at the -y wall, cam1 and cam2 at the +y wall
RIG_T_CAM = {
    0: np.eye(4),
    1: make_T(rotvec_to_matrix([0.0, np.pi, 0.0]) @ rotvec_to_matrix([0.05, 0.1, 0.0]), [0.1, 0.05, -0.2]),
    2: make_T(rotvec_to_matrix([0.0, np.pi, 0.0]) @ rotvec_to_matrix([-0.1, -0.15, 0.02]), [-0.15, 0.0, -0.25]),
    3: make_T(rotvec_to_matrix([0.08, -0.2, 0.0]), [0.12, 0.02, 0.05]),
}


def _rig_path(n: int) -> list[np.ndarray]:
    out = []
    for i in range(n):
        wobble = rotvec_to_matrix([0.05 * np.sin(i / 5), 0.15 * np.sin(i / 7), 0.04 * np.cos(i / 4)])
        out.append(make_T(_facing([0, -1, 0]) @ wobble, [0.07 * i, 0.2 * np.sin(i / 9), 0.05 * np.cos(i / 6)]))
    return out


def _problem(n: int = 60, noise_px: float = 0.1, seed: int = 0) -> tuple[RigProblem, list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    rig = _rig_path(n)
    obs = []
    for rig_T_cam in RIG_T_CAM.values():
        frame, tag, corners = [], [], []
        for s, map_T_rig in enumerate(rig):
            cam_T_map = invert_T(map_T_rig @ rig_T_cam)
            for t, map_T_tag in TAGS.items():
                M = cam_T_map @ map_T_tag
                to_cam = -M[:3, 3] / np.linalg.norm(M[:3, 3])
                if float(-M[:3, 2] @ to_cam) < np.cos(np.radians(70)):  # seen edge-on or from behind
                    continue
                pts = tag_corners_tag(SIZE) @ M[:3, :3].T + M[:3, 3]
                uv, ok = CAMERA.project_valid(pts)
                if np.all(ok) and np.all(CAMERA.in_image(uv, margin=-5)):
                    frame.append(s)
                    tag.append(t)
                    corners.append(uv + rng.normal(0.0, noise_px, uv.shape))
        m = len(frame)
        o, bad = make_observations(
            np.asarray(frame), np.asarray(tag), np.full(m, SIZE), np.asarray(corners).reshape(m, 4, 2), CAMERA
        )
        assert bad == 0
        obs.append(o)
    prior: dict[int, tuple[np.ndarray, np.ndarray] | None] = {
        c: (RIG_T_CAM[c], np.eye(6) * 1e3) for c in (1, 2, 3)
    }  # 1 mm / 1 mrad, as test_20's
    tie = PosePrior(TAGS[0], np.full(3, 1e-3), np.full(3, 1.0))  # test_20's tag 45: rotation held at 1 rad
    body = PosePrior(np.eye(4), np.full(3, 1e-4), np.full(3, 1e-5))
    prob = RigProblem(obs, [CAMERA] * 4, {0: np.eye(4)}, prior, {0: (0, tie)}, {0: body})
    return prob, rig


def test_the_scene_is_split_as_intended() -> None:
    prob, _ = _problem()
    seen = [set(o.tag.tolist()) for o in prob.obs]
    assert 0 in seen[1] and 0 not in seen[0] | seen[3]
    assert not (seen[0] | seen[3]) & (seen[1] | seen[2])  # the two groups share no tag
    assert all(len(s) >= 5 for s in seen)


@pytest.mark.slow
def test_rig_groups_without_the_anchor_are_placed_through_the_rig() -> None:
    prob, rig = _problem()
    init = initial_state(prob, known_world_tags(prob))
    assert set(init.map_T_tag) == set(TAGS)  # the -y wall too, through the extrinsics
    assert len(init.map_T_rig) == len(rig)
    err0 = [np.linalg.norm(init.map_T_tag[t][:3, 3] - TAGS[t][:3, 3]) for t in range(20, 30)]
    assert max(err0) < 0.05  # placed within a few cm before the solve
    res = solve_rig(prob, init, RigOptions())
    st = res.state
    assert len(st.map_T_rig) == len(rig) and set(st.map_T_tag) == set(TAGS)
    tag_err = [np.linalg.norm(st.map_T_tag[t][:3, 3] - T[:3, 3]) for t, T in TAGS.items()]
    rig_err = [np.linalg.norm(st.map_T_rig[s][:3, 3] - T[:3, 3]) for s, T in enumerate(rig)]
    rig_ang = [np.degrees(rotation_angle(st.map_T_rig[s][:3, :3], T[:3, :3])) for s, T in enumerate(rig)]
    # the map turns about tag 0 by the error of that one tag's measured orientation (~0.05 deg here)
    assert max(tag_err) < 0.008 and np.median(rig_err) < 0.005 and np.median(rig_ang) < 0.15
    assert res.damped == ["tag 0 rotation"]  # as test_20's tag 45: Cholesky alone calls it indeterminate
    for c in (1, 2, 3):
        assert np.linalg.norm(st.rig_T_cam[c][:3, 3] - RIG_T_CAM[c][:3, 3]) < 0.003
    for r in rig_residuals(prob, st):
        assert np.sqrt(np.nanmean(r**2)) < 0.3  # 0.1 px noise per coordinate


def test_newton_step_damped_and_qr_steps_are_exact() -> None:
    """The damped solve (its auxiliary variable eliminated last) and the QR fallback both equal the
    plain Gauss-Newton step, and the damped marginals the plain ones."""
    import gtsam
    from gtsam.symbol_shorthand import X

    from vispose.tagslam.factors import pose3
    from vispose.tagslam.newton import NewtonStep

    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    rng = np.random.default_rng(1)
    truth = [make_T(rotvec_to_matrix(rng.normal(0, 0.3, 3)), rng.normal(0, 1, 3)) for _ in range(4)]
    loose = gtsam.noiseModel.Diagonal.Sigmas(np.array([1.0, 1.0, 1.0, 1e-3, 1e-3, 1e-3]))
    graph.add(gtsam.PriorFactorPose3(X(0), pose3(truth[0]), loose))
    for a in range(3):
        z = pose3(invert_T(truth[a]) @ truth[a + 1])
        graph.add(gtsam.BetweenFactorPose3(X(a), X(a + 1), z, gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)))
    for a, T in enumerate(truth):
        values.insert(X(a), pose3(T @ make_T(rotvec_to_matrix(rng.normal(0, 0.05, 3)), rng.normal(0, 0.05, 3))))
    lin = graph.linearize(values)
    plain = NewtonStep(graph).solve(lin)
    cov_plain = NewtonStep(graph).marginal_covariances(graph, values, [X(2)])[X(2)]
    for qr in (False, True):
        step = NewtonStep(graph, [(X(0), [0, 1, 2])])
        step.active, step.qr = True, qr  # as after an indeterminate system (and a refused damped one)
        damped = step.solve(lin)
        for a in range(4):
            assert np.allclose(np.asarray(damped.at(X(a))), np.asarray(plain.at(X(a))), atol=1e-7)
        cov = step.marginal_covariances(graph, values, [X(2)])[X(2)]
        assert np.allclose(cov, cov_plain, rtol=1e-4, atol=1e-6)


def test_estimated_extrinsic_starts_robust_to_flipped_frames() -> None:
    """An extrinsic without a prior starts from the rig and camera poses at their shared stamps;
    a third of them flipped (IPPE's other solution, 40 degrees off) must not drag it (test_8's
    cameras started 7-18 degrees off with a plain chordal mean)."""

    from vispose.tagslam.rig_init import _rig_poses

    rng = np.random.default_rng(3)
    rig_T_cam1 = make_T(rotvec_to_matrix([0.1, 0.6, 0.0]), [0.13, 0.0, -0.1])
    rig = {s: make_T(rotvec_to_matrix(rng.normal(0, 0.5, 3)), rng.normal(0, 1, 3)) for s in range(30)}
    flip = make_T(rotvec_to_matrix([np.radians(40), 0, 0]), [0.05, 0, 0])
    cam1 = {s: T @ rig_T_cam1 @ (flip if s % 3 == 0 else np.eye(4)) for s, T in rig.items()}
    prob = RigProblem([], [], {0: np.eye(4)}, {1: None}, {}, {})
    _, rig_T_cam = _rig_poses(prob, {0: rig, 1: cam1}, {0: dict.fromkeys(rig, 4), 1: dict.fromkeys(rig, 4)})
    assert np.degrees(rotation_angle(rig_T_cam[1][:3, :3], rig_T_cam1[:3, :3])) < 1e-6
    assert np.linalg.norm(rig_T_cam[1][:3, 3] - rig_T_cam1[:3, 3]) < 1e-9


def test_rig_pose_of_a_stamp_is_the_one_every_camera_agrees_with(tmp_path) -> None:
    """rig_init._rig_consistent: a stamp's rig pose from one camera's flipped pose is replaced by
    another camera's, the one all the stamp's observations fit (test_8: 14 stamps 0.3-4 m off)."""
    from tagslam_bag_fixtures import RIG_T_CAM1, write_problem

    from vispose.tagslam.bag import load_bag_detections
    from vispose.tagslam.bodies import build_rig_problem
    from vispose.tagslam.rig_files import load_rig_cameras
    from vispose.tagslam.rig_init import _rig_consistent
    from vispose.tagslam.tagslam_config import load_tagslam_config

    truth = write_problem(tmp_path / "p", n_stamps=6)
    f = tmp_path / "p"
    cams = load_rig_cameras(f / "cameras.yaml")
    det = load_bag_detections(f / "tag_detections.bag", [c.tagtopic for c in cams], [c.name for c in cams])
    prob, stamps, _, _ = build_rig_problem(det, load_tagslam_config(f / "tagslam.yaml"), cams, {})
    rig = {k: truth["map_T_rig"][int(ns)] for k, ns in enumerate(stamps)}
    rig_T_cam = {0: np.eye(4), 1: RIG_T_CAM1}
    cam_poses = {c: {k: T @ X for k, T in rig.items()} for c, X in rig_T_cam.items()}
    flip = make_T(rotvec_to_matrix([0.6, 0.0, 0.0]), [0.3, 0.0, 0.0])
    cam_poses[0][2] = cam_poses[0][2] @ flip
    start = {**rig, 2: cam_poses[0][2]}
    out = _rig_consistent(prob, start, rig_T_cam, cam_poses, truth["map_T_tag"], 10.0)
    assert np.allclose(out[2], rig[2], atol=1e-9)
    assert all(np.allclose(out[k], rig[k], atol=1e-9) for k in rig)
    assert not np.allclose(invert_T(start[2]) @ rig[2], np.eye(4), atol=1e-3)
