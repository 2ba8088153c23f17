"""Extrinsic calibration where camera_poses.yaml is absent or lists only some cameras: the
cameras without a prior get their extrinsic estimated (synthetic bag of
tests/fixtures/tagslam_bag_fixtures.py: cam0 is the rig, cam1 at RIG_T_CAM1)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import RIG_T_CAM1, write_problem

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.transforms import rotation_angle


@pytest.mark.slow
@pytest.mark.parametrize("with_poses", [True, False])
def test_extrinsic_estimated_with_and_without_camera_poses(tmp_path: Path, with_poses: bool) -> None:
    truth = write_problem(tmp_path, n_stamps=16)
    files = [tmp_path / n for n in ("tagslam.yaml", "cameras.yaml")]
    poses = tmp_path / "camera_poses.yaml" if with_poses else None  # it lists cam0 only
    run = run_tagslam_bag(*files, poses, tmp_path / "tag_detections.bag", None, BagOptions(covariances=False))
    est = run.result.state.rig_T_cam[1]
    assert np.linalg.norm(est[:3, 3] - RIG_T_CAM1[:3, 3]) < 5e-3
    assert np.degrees(rotation_angle(est[:3, :3], RIG_T_CAM1[:3, :3])) < 0.5
    assert "extrinsics estimated: cam1" in run.summary()
    note = [n for n in run.notes if n.startswith("rig frame: cam0's")]
    assert bool(note) is not with_poses
    for s, ns in enumerate(truth["stamps"]):
        assert np.linalg.norm(run.map_T_rig[s][:3, 3] - truth["map_T_rig"][ns][:3, 3]) < 1e-2
