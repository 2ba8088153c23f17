"""Honest per-stamp sigmas on the bag path where a pose rests on one tag (issue #26 §2,
vispose/tagslam/ambiguity.py applied to ``RigResult.rig_cov`` and ``moving_cov``).

Scene (TagSLAM's files and a ROS1 bag, tests/fixtures/tagslam_bag_fixtures.py): 9 tags of 0.1 m
on the floor 0.8 m apart (tag 0 at the map origin, its pose given), a rig of one camera, or two
(the second turned 0.6 rad about its y axis, both extrinsics given), at 60 stamps drawn
independently 0.5-1.0 m above the floor looking down (no odometry: no temporal neighbour to tell
the two IPPE solutions of a lone tag apart); a tag is detected within 45 degrees of the optical
axis and above 12 px a side, its corners with 0.5 px noise (the config's pixel_noise).

Measured over seeds 0-7, one and two cameras (16 scenes; one camera: 10-18 single-tag stamps of
~55 posed, two: 1-6): before, the stamp covariance was the one given the map and the curvature of
one minimum, and the true position error lay within 2 sigma on 24-72 % of the stamps (single-tag
stamps down to 0 %); with the map's share (covariance.py) and the other minima (ambiguity.py) on
95-100 % (single-tag 83-100 %), the map's share alone 83-100 % (single-tag 36-100 %). The test
takes the scenes whose solve poses >= 90 % of the stamps with tags.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from tagslam_bag_fixtures import CAMERA, T0_NS, camera_pose_yaml, camera_yaml, pose_yaml, write_bag
from tagslam_fixtures import look_at

import vispose.tagslam.covariance as cv
from vispose.tagslam.rig_api import BagOptions, BagRunResult, run_tagslam_bag
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix

NOISE_PX = 0.5
SIZE = 0.1
RIG_T_CAM1 = make_T(rotvec_to_matrix([0.0, 0.6, 0.0]), [0.1, 0.0, 0.0])

CONFIG = (
    f"tagslam_parameters:\n  pixel_noise: {NOISE_PX}\n  minimum_viewing_angle: 0.0\n"
    "body_defaults:\n  position_noise: 0.05\n  rotation_noise: 0.01\ndefault_body: room\nbodies:\n"
    f" - room:\n     is_static: true\n     default_tag_size: {SIZE}\n"
    + pose_yaml(5, "1.0e-6", "1.0e-6")
    + f"     type: simple\n     tags:\n       - id: 0\n         size: {SIZE}\n"
    + pose_yaml(9, "1.0e-6", "1.0e-6")
    + " - rig:\n     is_static: false\n     type: simple\n"
)


def floor_tags(seed: int) -> dict[int, np.ndarray]:
    """``map_T_tag`` (TagSLAM's tag frame: z out of the face, here up) of 9 tags 0.8 m apart,
    tag 0 at the origin, the others with a random yaw and a slight tilt."""
    rng = np.random.default_rng(seed)
    out = {}
    for n in range(9):
        r, c = divmod(n, 3)
        pos = [0.8 * c, 0.8 * r, 0.0]
        rot = [*rng.uniform(-0.15, 0.15, 2), rng.uniform(-np.pi, np.pi)] if n else [0.0, 0.0, 0.0]
        out[n] = make_T(rotvec_to_matrix(rot), pos)
    return out


def detections(
    map_T_cam: np.ndarray, tags: dict[int, np.ndarray], rng: np.random.Generator, sizes: dict[int, float] | None = None
) -> list:
    """``(tag, corners uv with noise, cam_T_tag, size)`` of each tag detected (see the module
    docstring); ``sizes``: those of tags other than :data:`SIZE`."""
    out = []
    for t, map_T_tag in tags.items():
        size = (sizes or {}).get(t, SIZE)
        corners = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]]) * size / 2  # TagSLAM's order
        cam_T_tag = invert_T(map_T_cam) @ map_T_tag
        pts = corners @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]
        uv, ok = CAMERA.project_valid(pts)
        off_axis = np.degrees(np.arccos(pts[:, 2] / np.linalg.norm(pts, axis=1))).max()
        if np.all(ok) and np.all(CAMERA.in_image(uv)) and off_axis < 45 and np.linalg.norm(uv[1] - uv[0]) > 12:
            out.append((t, uv + rng.normal(0, NOISE_PX, uv.shape), cam_T_tag, size))
    return out


def write_scene(folder: Path, seed: int, n_cameras: int, n: int = 60) -> list[np.ndarray]:
    """The four files of the scene into ``folder``; returns the true ``map_T_rig`` per stamp."""
    folder.mkdir(parents=True, exist_ok=True)
    names = [f"cam{c}" for c in range(n_cameras)]
    (folder / "tagslam.yaml").write_text(CONFIG)
    (folder / "cameras.yaml").write_text("".join(camera_yaml(c) for c in names))
    poses = camera_pose_yaml("cam0", "1.0e12")
    if n_cameras == 2:  # cam1's extrinsic given too, at RIG_T_CAM1
        R, t = RIG_T_CAM1[:3, :3], RIG_T_CAM1[:3, 3]
        rv = np.arctan2(R[0, 2], R[0, 0])
        one = camera_pose_yaml("cam1", "1.0e12")
        one = one.replace("position: {x: 0, y: 0, z: 0}", f"position: {{x: {t[0]}, y: {t[1]}, z: {t[2]}}}")
        poses += one.replace("rotation: {x: 0, y: 0, z: 0}", f"rotation: {{x: 0, y: {rv}, z: 0}}")
    (folder / "camera_poses.yaml").write_text(poses)
    rng = np.random.default_rng(seed)
    tags = floor_tags(seed)
    truth, messages = [], []
    for i in range(n):
        eye = np.array([rng.uniform(-0.16, 1.76), rng.uniform(-0.16, 1.76), rng.uniform(0.5, 1.0)])
        target = eye * [1, 1, 0] + np.r_[rng.normal(0, 0.3, 2), 0]
        map_T_rig = look_at(eye, target, up=np.r_[rng.normal(0, 1, 2), 0])
        truth.append(map_T_rig)
        for c in range(n_cameras):
            map_T_cam = map_T_rig @ (RIG_T_CAM1 if c == 1 else np.eye(4))
            messages.append((T0_NS + i * 100_000_001, c, detections(map_T_cam, tags, rng)))
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    return truth


@dataclass
class StampCoverage:
    """Per posed stamp with a covariance: tag observations used, true position error and sigma (m)."""

    n_obs: np.ndarray
    error_m: np.ndarray
    sigma_m: np.ndarray
    stamps_with_tags: int

    def within(self, k: float = 2.0, single: bool | None = None) -> float:
        m = np.ones(len(self.n_obs), bool) if single is None else (self.n_obs == 1) == single
        return float(np.mean(self.error_m[m] <= k * self.sigma_m[m]))


def _files(folder: Path) -> tuple[Path, Path, Path, Path]:
    """tagslam.yaml, cameras.yaml, camera_poses.yaml and the bag of a scene in ``folder``."""
    return folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml", folder / "tag_detections.bag"


def solve_scene(folder: Path, seed: int, n_cameras: int) -> tuple[BagRunResult, StampCoverage]:
    truth = write_scene(folder, seed, n_cameras)
    args = _files(folder)
    run = run_tagslam_bag(*args, None, BagOptions())
    res = run.result
    stamps = sorted(s for s in res.state.map_T_rig if s in res.rig_cov)
    frames = np.concatenate([o.frame[u] for o, u in zip(run.problem.obs, res.used)])
    n_obs = np.array([int(np.sum(frames == s)) for s in stamps])
    err = np.array([np.linalg.norm(res.state.map_T_rig[s][:3, 3] - truth[s][:3, 3]) for s in stamps])
    sig = np.array([np.sqrt(np.trace(res.rig_cov[s][3:, 3:])) for s in stamps])
    seen = len({int(f) for o in run.problem.obs for f in o.frame})
    return run, StampCoverage(n_obs, err, sig, seen)


PUCK = " - puck:\n     is_static: false\n     type: simple\n     tags:\n       - id: 20\n         size: 0.06\n"


def write_puck_scene(folder: Path, seed: int, n: int = 60, fake_odom: float | None = None) -> list[np.ndarray]:
    """The one-camera scene with a moving body ``puck`` carrying one tag (id 20, at its origin,
    ``body_T_tag`` given) on the floor, the camera above it; returns the true ``map_T_puck``.
    ``fake_odom`` (m, rad): the puck slides 1 cm and turns 0.01 rad a stamp along a line, with
    fake odometry of that noise (else it is drawn anew each stamp, without)."""
    folder.mkdir(parents=True, exist_ok=True)
    puck = PUCK.replace("     tags:\n", f"     fake_odom_translation_noise: {fake_odom}\n"
                        f"     fake_odom_rotation_noise: {fake_odom}\n     tags:\n") if fake_odom else PUCK  # fmt: skip
    (folder / "tagslam.yaml").write_text(CONFIG + puck + pose_yaml(9, "1.0e-6", "1.0e-6"))
    (folder / "cameras.yaml").write_text(camera_yaml("cam0"))
    (folder / "camera_poses.yaml").write_text(camera_pose_yaml("cam0", "1.0e12"))
    rng = np.random.default_rng(seed)
    tags = floor_tags(seed)
    truth, messages = [], []
    for i in range(n):
        at = np.array([rng.uniform(0.0, 1.6), rng.uniform(0.0, 1.6), 0.05])
        map_T_puck = make_T(rotvec_to_matrix([*rng.uniform(-0.1, 0.1, 2), rng.uniform(-np.pi, np.pi)]), at)
        if fake_odom:
            at = np.array([0.2 + 0.01 * i, 0.5 + 0.005 * i, 0.05])
            map_T_puck = make_T(rotvec_to_matrix([0.0, 0.0, 0.01 * i]), at)
        eye = at + np.r_[rng.normal(0, 0.15, 2), rng.uniform(0.8, 1.1)]
        map_T_rig = look_at(eye, at + np.r_[rng.normal(0, 0.05, 2), 0], up=np.r_[rng.normal(0, 1, 2), 0])
        truth.append(map_T_puck)
        messages.append((T0_NS + i * 100_000_001, 0, detections(map_T_rig, {**tags, 20: map_T_puck}, rng, {20: 0.06})))
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    return truth


def _no_widening():
    """The stamp covariances without the other-minimum widening (vispose/tagslam/ambiguity.py)."""
    return mock.patch("vispose.tagslam.covariance.inflate_ambiguous_stamps", lambda *a: (0, 0))


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "n_cameras"), [(0, 1), (2, 1), (4, 1), (0, 2), (3, 2)])
def test_true_error_within_two_sigma_on_90_percent_of_stamps_single_tag_stamps_included(
    tmp_path: Path, seed: int, n_cameras: int
) -> None:
    _, cov = solve_scene(tmp_path / "p", seed, n_cameras)
    single = cov.n_obs == 1
    assert single.sum() >= (10 if n_cameras == 1 else 2)  # the scene is what it says
    assert len(cov.n_obs) >= 0.9 * cov.stamps_with_tags  # posed, not dropped to look honest
    assert cov.within(2.0) >= 0.9
    assert cov.within(2.0, single=True) >= 0.8
    assert np.median(cov.error_m / cov.sigma_m) > 0.3  # not widened everywhere to look honest


@pytest.mark.slow
def test_without_the_widening_single_tag_stamps_are_overconfident(tmp_path: Path) -> None:
    """The measurement the widening answers (and the proof the test above can fail)."""
    with _no_widening():
        _, cov = solve_scene(tmp_path / "p", 4, 1)
    assert cov.within(2.0, single=True) < 0.7
    assert cov.within(2.0, single=False) >= 0.9  # the map's share alone holds the others


@pytest.mark.slow
def test_a_moving_body_seen_through_one_small_tag_gets_its_other_minimum(tmp_path: Path) -> None:
    """The puck's 6 cm tag, 16-20 px a side, seen head-on: its orientation 5-55 degrees off, the
    other IPPE minimum about as good as the solved one."""
    folder = tmp_path / "q"
    truth = write_puck_scene(folder, 0)
    args = _files(folder)
    within = {}
    for widened in (True, False):
        with nullcontext() if widened else _no_widening():
            run = run_tagslam_bag(*args, None, BagOptions())
        st, covs = run.result.state, run.result.moving_cov
        assert len(covs) >= 55  # of 60 stamps
        err = np.array([rotation_angle(st.map_T_moving[k][:3, :3], truth[k[1]][:3, :3]) for k in sorted(covs)])
        sigma = np.array([np.sqrt(np.trace(covs[k][:3, :3])) for k in sorted(covs)])
        within[widened] = float(np.mean(err <= 2 * sigma))
    assert within[True] >= 0.9 and within[False] < 0.7, within


@pytest.mark.slow
def test_a_moving_body_whose_fake_odometry_rules_out_the_other_minimum_is_not_widened(tmp_path: Path) -> None:
    """The puck sliding slowly with fake odometry (2 cm / 0.02 rad a stamp): its other IPPE minima,
    5-55 degrees away, are scored by the links to its neighbouring poses too
    (ambiguity.link_chi2 on its ``d``) and get no weight, its sigma stays its exact marginal;
    scored on its corners alone it is widened (measured, seed 0: orientation sigma / marginal
    median 1.000, max 1.002; corners alone 6.4, max 11.4; within 2 sigma 97 %)."""
    folder = tmp_path / "q"
    truth = write_puck_scene(folder, 0, fake_odom=0.02)
    args = _files(folder)
    widen = cv.inflate_ambiguous_stamps
    corners_only = mock.patch.object(
        cv, "inflate_ambiguous_stamps", lambda out, prob, noise, *_: widen(out, prob, noise)
    )
    sigma, within = {}, {}
    for mode, ctx in (("links", nullcontext()), ("none", _no_widening()), ("corners", corners_only)):
        with ctx:
            run = run_tagslam_bag(*args, None, BagOptions())
        st, covs = run.result.state, run.result.moving_cov
        keys = sorted(covs)
        assert len(keys) >= 55  # of 60 stamps
        err = np.array([rotation_angle(st.map_T_moving[k][:3, :3], truth[k[1]][:3, :3]) for k in keys])
        sigma[mode] = np.array([np.sqrt(np.trace(covs[k][:3, :3])) for k in keys])
        within[mode] = float(np.mean(err <= 2 * sigma[mode]))
    assert np.median(sigma["corners"] / sigma["none"]) > 1.3  # the scene has minima to rule out
    ratio = sigma["links"] / sigma["none"]
    assert np.median(ratio) == pytest.approx(1.0, abs=0.02) and ratio.max() < 1.1, ratio
    assert within["links"] >= 0.9, within
