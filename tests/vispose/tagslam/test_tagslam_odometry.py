"""A moving body's odometry from the bag (vispose.tagslam.odometry): stamps without tags posed
through TagSLAM-style relative pose factors, ``T_body_odom`` applied."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import CONFIG, write_bag, write_problem

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.transforms import invert_T, make_T, matrix_to_rotvec, rotation_angle, rotvec_to_matrix

BODY_T_IMU = make_T(rotvec_to_matrix([0.1, -3.0, 0.05]), [0.03, -0.02, 0.01])
ODOM_T_MAP = make_T(rotvec_to_matrix([0.0, 0.0, 1.2]), [5.0, -1.0, 0.3])  # the odometry's own world


def _config() -> str:
    rv, t = matrix_to_rotvec(BODY_T_IMU[:3, :3]), BODY_T_IMU[:3, 3]
    xyz = lambda v: "{" + ", ".join(f"{a}: {float(x)!r}" for a, x in zip("xyz", v)) + "}"  # noqa: E731
    odom = (
        '     odom_topic: "/rig/odom"\n     odom_frame_id: odom\n     odom_acceleration: 1.0\n'
        f"     odom_angular_acceleration: 1.0\n     T_body_odom:\n       position: {xyz(t)}\n"
        f"       rotation: {xyz(rv)}\n"
    )
    return CONFIG.replace(
        " - rig:\n     is_static: false\n     type: simple\n",
        " - rig:\n     is_static: false\n     type: simple\n" + odom,
    )


def test_odometry_keys_are_read(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(_config())
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    spec = cfg.body("rig").odometry
    assert spec is not None and spec.topic == "/rig/odom" and spec.acceleration == (1.0, 10.0)
    assert np.allclose(spec.body_T_odom, BODY_T_IMU, atol=1e-12) and spec.fixed_noise is None
    assert "bodies[2].rig.odom_frame_id" in cfg.ignored and not any("odom_topic" in k for k in cfg.ignored)


@pytest.mark.slow
def test_stamps_without_tags_are_posed_through_odometry(tmp_path: Path) -> None:
    folder = tmp_path / "p"
    truth = write_problem(folder, n_stamps=12)
    (folder / "tagslam.yaml").write_text(_config())
    blind = set(truth["stamps"][4:8])  # no tag seen at these stamps
    messages = [(ns, c, [] if ns in blind else dets) for ns, c, dets in truth["messages"]]
    odometry = [(ns, ODOM_T_MAP @ T @ BODY_T_IMU) for ns, T in truth["map_T_rig"].items()]
    odometry.append((truth["stamps"][-1] + 7, odometry[-1][1]))  # at no stamp of the solve
    (folder / "tag_detections.bag").unlink()
    write_bag(folder / "tag_detections.bag", "ros1", messages, odometry=odometry)
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    run = run_tagslam_bag(*args, folder / "tag_detections.bag", None, BagOptions(covariances=False))
    summary = run.summary()
    assert "odometry: 13 messages on /rig/odom, 12 at a stamp of the solve (1 at none: not used), 11" in summary
    assert "stamps posed through odometry alone (no tag in any camera): 4" in summary
    ours = run.trajectories()["rig"]
    assert sorted(ours) == truth["stamps"]
    for ns in sorted(blind):  # as good as the tag-posed stamps either side (a few mm)
        want = truth["map_T_rig"][ns]
        assert np.linalg.norm(ours[ns][:3, 3] - want[:3, 3]) < 0.015
        assert np.degrees(rotation_angle(ours[ns][:3, :3], want[:3, :3])) < 0.5
    chain = truth["stamps"][3:9]  # the motion between them is the odometry's (T_body_odom applied)
    for a, b in pairwise(chain):
        got = invert_T(ours[a]) @ ours[b]
        want = invert_T(truth["map_T_rig"][a]) @ truth["map_T_rig"][b]
        assert np.linalg.norm(got[:3, 3] - want[:3, 3]) < 0.003
        assert np.degrees(rotation_angle(got[:3, :3], want[:3, :3])) < 0.1
