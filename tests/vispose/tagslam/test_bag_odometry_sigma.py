"""Honest per-stamp sigmas on the bag path where odometry links the stamps (issue #26 §2,
vispose/tagslam/covariance.py: the exact marginal of each stamp through the chain, the map's
uncertainty included; then the IPPE widening of vispose/tagslam/ambiguity.py).

Scene: the floor of test_bag_ambiguity.py (9 tags of 0.1 m, 0.8 m apart, only tag 0's pose
given), a rig of one camera flown along a smooth loop 0.5-0.9 m above it, looking down, at 80
stamps; the rig's ``odom_topic`` in the bag: the true motion between consecutive stamps with the
config's fixed noise (``odom_translation_noise`` / ``odom_rotation_noise``) drawn into it, so the
odometry drifts as a real one does. Corners with 0.5 px noise (the config's pixel_noise).
"""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import T0_NS, camera_pose_yaml, camera_yaml, write_bag
from tagslam_fixtures import look_at
from test_bag_ambiguity import CONFIG, detections, floor_tags

from vispose.tagslam.rig_api import BagOptions, BagRunResult, run_tagslam_bag
from vispose.transforms import invert_T, make_T, rotvec_to_matrix

ODOM_POSITION_NOISE = 0.004  # m per link
ODOM_ROTATION_NOISE = 0.004  # rad per link
ODOM = (
    '     odom_topic: "/rig/odom"\n'
    f"     odom_translation_noise: {ODOM_POSITION_NOISE}\n     odom_rotation_noise: {ODOM_ROTATION_NOISE}\n"
)


def loop_path(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``map_T_rig`` along a smooth loop over the floor tags (centre 0.8, 0.8), looking down with
    a slowly turning yaw and a random phase, height 0.5-0.9 m."""
    phase, out = rng.uniform(0, 2 * np.pi), []
    for i in range(n):
        a = phase + 2 * np.pi * i / n
        eye = np.array([0.8 + 0.75 * np.cos(a), 0.8 + 0.6 * np.sin(2 * a), 0.7 + 0.2 * np.sin(3 * a)])
        target = eye * [1, 1, 0] + [0.15 * np.sin(5 * a), 0.15 * np.cos(4 * a), 0.0]
        out.append(look_at(eye, target, up=np.array([np.cos(a / 2), np.sin(a / 2), 0.0])))
    return out


def noisy_odometry(truth: list[np.ndarray], rng: np.random.Generator) -> list[np.ndarray]:
    """``odom_T_rig`` per stamp: the true motions, each with the links' noise (rotation and
    position in the previous pose's frame), chained from an arbitrary origin."""
    odom = [make_T(rotvec_to_matrix([0.0, 0.0, 0.7]), [3.0, -2.0, 0.5]) @ truth[0]]
    for a, b in pairwise(truth):
        noise = make_T(rotvec_to_matrix(rng.normal(0, ODOM_ROTATION_NOISE, 3)), rng.normal(0, ODOM_POSITION_NOISE, 3))
        odom.append(odom[-1] @ invert_T(a) @ b @ noise)
    return odom


def write_odometry_scene(folder: Path, seed: int, n: int = 80) -> list[np.ndarray]:
    """The four files of the scene into ``folder``; returns the true ``map_T_rig`` per stamp."""
    folder.mkdir(parents=True, exist_ok=True)
    rig = " - rig:\n     is_static: false\n     type: simple\n"
    (folder / "tagslam.yaml").write_text(CONFIG.replace(rig, rig + ODOM))
    (folder / "cameras.yaml").write_text(camera_yaml("cam0"))
    (folder / "camera_poses.yaml").write_text(camera_pose_yaml("cam0", "1.0e12"))
    rng = np.random.default_rng(seed)
    tags = floor_tags(seed)
    truth = loop_path(rng, n)
    stamps = [T0_NS + i * 100_000_001 for i in range(n)]
    messages = [(ns, 0, detections(T, tags, rng)) for ns, T in zip(stamps, truth)]
    odometry = list(zip(stamps, noisy_odometry(truth, rng)))
    write_bag(folder / "tag_detections.bag", "ros1", messages, odometry=odometry)
    return truth


def scene_files(folder: Path) -> tuple[Path, Path, Path, Path]:
    """tagslam.yaml, cameras.yaml, camera_poses.yaml and the bag written into ``folder``."""
    return (
        folder / "tagslam.yaml",
        folder / "cameras.yaml",
        folder / "camera_poses.yaml",
        folder / "tag_detections.bag",
    )


def solve_odometry_scene(folder: Path, seed: int) -> tuple[BagRunResult, np.ndarray, np.ndarray, np.ndarray]:
    """The scene solved: its run, and per posed stamp with a covariance the tag observations
    used, the true position error and the position sigma (m)."""
    truth = write_odometry_scene(folder, seed)
    run = run_tagslam_bag(*scene_files(folder), None, BagOptions())
    res = run.result
    stamps = sorted(s for s in res.state.map_T_rig if s in res.rig_cov)
    frames = np.concatenate([o.frame[u] for o, u in zip(run.problem.obs, res.used)])
    n_obs = np.array([int(np.sum(frames == s)) for s in stamps])
    err = np.array([np.linalg.norm(res.state.map_T_rig[s][:3, 3] - truth[s][:3, 3]) for s in stamps])
    sigma = np.array([np.sqrt(np.trace(res.rig_cov[s][3:, 3:])) for s in stamps])
    return run, n_obs, err, sigma


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stamps_linked_by_odometry_have_their_true_error_within_two_sigma(tmp_path: Path, seed: int) -> None:
    """Measured over seeds 0-5: within 2 sigma on 100 % of the stamps (single-tag ones too),
    median error / sigma 0.33-0.70, 6-dof Mahalanobis^2 mean 2.1-10.8 (6 expected; the map's
    error is one draw per scene); before (the covariance given the map, a lower bound) 24-30 %."""
    run, n_obs, err, sigma = solve_odometry_scene(tmp_path / "p", seed)
    assert "odometry: 80 messages on /rig/odom" in run.summary()
    assert len(err) == 80 and (n_obs == 1).sum() >= 10  # every stamp posed; the scene is what it says
    assert not any("lower bound" in line for line in run.result.covariance_skipped)
    within = err <= 2 * sigma
    assert within.mean() >= 0.9 and within[n_obs == 1].mean() >= 0.9, (within.mean(), within[n_obs == 1].mean())
    assert np.median(err / sigma) > 0.3  # not widened everywhere to look honest


@pytest.mark.slow
def test_odometry_rules_out_the_other_ippe_minimum_of_single_tag_stamps(tmp_path: Path) -> None:
    """The IPPE alternatives of a single-tag stamp (10-30 deg away) are scored by the odometry
    links to the neighbouring stamps too (vispose/tagslam/ambiguity.py, ``link_chi2``), which rule
    them out: the widened sigma equals the exact marginal (measured, seeds 0-2: median and max
    ratio 1.000 on the 14-17 single-tag stamps; scored on their corners alone the median was
    1.53-2.11, the max 13-23), and the true error stays within 2 sigma."""
    from unittest import mock

    import vispose.tagslam.covariance as cv

    widen = cv.inflate_ambiguous_stamps
    _, n_obs, err, sigma = solve_odometry_scene(tmp_path / "links", 0)
    with mock.patch.object(cv, "inflate_ambiguous_stamps", lambda *a, **k: (0, 0)):
        _, _, _, marginal = solve_odometry_scene(tmp_path / "none", 0)
    with mock.patch.object(cv, "inflate_ambiguous_stamps", lambda out, prob, noise, *_: widen(out, prob, noise)):
        _, _, _, corners_only = solve_odometry_scene(tmp_path / "corners", 0)
    one = n_obs == 1
    assert one.sum() >= 10
    assert np.median(corners_only[one] / marginal[one]) > 1.3  # the scene has alternatives to rule out
    ratio = sigma[one] / marginal[one]
    assert np.median(ratio) == pytest.approx(1.0, abs=0.02) and ratio.max() < 1.1, ratio
    assert (err <= 2 * sigma)[one].mean() >= 0.9 and (err <= 2 * sigma).mean() >= 0.9
