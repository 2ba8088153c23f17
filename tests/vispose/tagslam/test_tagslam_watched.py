"""Static cameras watching a moving body (vispose.tagslam.watched): the fixture's scene read the
other way round: the rig holds still and the tag body moves by the inverse of the rig's path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import CONFIG, pose_yaml, write_problem

from vispose.errors import VisposeError
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.rig_files import load_rig_cameras
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.tagslam.tum import load_tum
from vispose.tagslam.watched import watched_body
from vispose.transforms import invert_T, rotation_angle

_RIG_STATIC = " - rig:\n     is_static: true\n     type: simple\n" + pose_yaml(5, "1.0e-6", "1.0e-6")


def _watched_config(with_board: bool) -> str:
    head, board = CONFIG.split(" - board:")
    board = " - board:" + board.split(" - rig:")[0]
    head = head.replace("default_body: room\n", "").replace(
        " - room:\n     is_static: true", " - room:\n     is_static: false"
    )
    head = head.split("     pose:\n", 1)[0] + "     type: simple\n     tags:" + head.split("     tags:", 1)[1]
    return head + (board if with_board else "") + _RIG_STATIC


def _run(folder: Path, out: Path | None):
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    return run_tagslam_bag(*args, folder / "tag_detections.bag", out, BagOptions(covariances=False))


@pytest.mark.slow
def test_static_cameras_watching_a_moving_body(tmp_path: Path) -> None:
    truth = write_problem(tmp_path / "p", n_stamps=12)
    (tmp_path / "p" / "tagslam.yaml").write_text(_watched_config(with_board=False))
    run = _run(tmp_path / "p", tmp_path / "out")
    summary = run.summary()
    assert summary.startswith("bodies: room (moving, watched by 2 camera(s)), static: rig")
    assert "ids no body owns" in summary  # the board's tags: no body, counted
    ours = load_tum(tmp_path / "out" / "trajectory_room.tum")
    assert sorted(ours) == truth["stamps"]
    # the same problem unswapped (the room static, the rig moving): the same answer, inverted
    head = CONFIG.split(" - board:")[0].replace("default_body: room\n", "")
    (tmp_path / "p" / "tagslam.yaml").write_text(head + " - rig:\n     is_static: false\n     type: simple\n")
    plain = _run(tmp_path / "p", tmp_path / "plain").trajectories()["rig"]
    for s, map_T_rig in truth["map_T_rig"].items():
        want = invert_T(map_T_rig)  # the room moves by the inverse of the rig's path
        assert np.linalg.norm(ours[s][:3, 3] - want[:3, 3]) < 0.01
        assert np.degrees(rotation_angle(ours[s][:3, :3], want[:3, :3])) < 1.5  # 12 stamps, 4 tags, one known
        same = invert_T(plain[s])
        assert np.linalg.norm(ours[s][:3, 3] - same[:3, 3]) < 1e-5
        assert rotation_angle(ours[s][:3, :3], same[:3, :3]) < 1e-5


def test_static_cameras_and_static_tags_take_the_general_path(tmp_path: Path) -> None:
    """Static tags besides the one watched body: no swap (the general static-camera solve,
    tests/vispose/tagslam/test_static_cameras.py); the watched body alone: the swap."""
    write_problem(tmp_path / "p", n_stamps=4)
    cams = load_rig_cameras(tmp_path / "p" / "cameras.yaml")
    for with_board in (True, False):
        (tmp_path / "p" / "tagslam.yaml").write_text(_watched_config(with_board=with_board))
        swap = watched_body(load_tagslam_config(tmp_path / "p" / "tagslam.yaml"), cams)
        assert (swap is None) == with_board


def test_odometry_of_the_watched_body_is_fused(tmp_path: Path) -> None:
    """The watched body's odom_topic links its own poses: no swap (the general static-camera
    solve; tests/vispose/tagslam/test_moving_odometry.py), so a topic the bag lacks is an error
    naming it, not dropped in silence."""
    write_problem(tmp_path / "p", n_stamps=4)
    odom = "     odom_topic: /room/odom\n     odom_translation_noise: 0.01\n     odom_rotation_noise: 0.01\n"
    config = _watched_config(with_board=False).replace(
        " - room:\n     is_static: false\n", " - room:\n     is_static: false\n" + odom
    )
    assert "/room/odom" in config
    (tmp_path / "p" / "tagslam.yaml").write_text(config)
    cams = load_rig_cameras(tmp_path / "p" / "cameras.yaml")
    assert watched_body(load_tagslam_config(tmp_path / "p" / "tagslam.yaml"), cams) is None
    with pytest.raises(VisposeError, match="no nav_msgs/Odometry messages on /room/odom"):
        _run(tmp_path / "p", None)
