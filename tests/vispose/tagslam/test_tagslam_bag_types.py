"""The detection message types a bag may carry (vispose/tagslam/bag_msgs.py): TagSLAM's
apriltag_msgs (ROS1), ROS2's apriltag_msgs in a bag folder, and apriltag_ros' poses turned into
corners through the camera model; the same scene written each way gives the same solve."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import CAMERA, camera_detections, rig_path, typestore, write_bag, write_problem

from vispose.cli import main as cli_main
from vispose.errors import VisposeError
from vispose.tagslam.bag import BagDetections, load_bag_detections
from vispose.tagslam.bag_msgs import BUNDLE, POSE_CORNERS_NOTE, tag_corners_tagslam
from vispose.tagslam.bodies import _keep_mask
from vispose.tagslam.rig_files import load_rig_cameras
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.transforms import rotation_angle

TOPICS, NAMES = ["/cam0/tags", "/cam1/tags"], ["cam0", "cam1"]


def _bag(folder: Path, kind: str) -> Path:
    return folder / ("tag_detections" if kind == "ros2" else "tag_detections.bag")


@pytest.mark.parametrize("kind", ["ros2", "apriltag_ros"])
def test_each_message_type_gives_the_detections_of_apriltag_msgs(tmp_path: Path, kind: str) -> None:
    ref = write_problem(tmp_path / "ros1", n_stamps=5)
    write_problem(tmp_path / kind, n_stamps=5, kind=kind)
    a = load_bag_detections(_bag(tmp_path / "ros1", "ros1"), TOPICS, NAMES, [CAMERA, CAMERA])
    b = load_bag_detections(_bag(tmp_path / kind, kind), TOPICS, NAMES, [CAMERA, CAMERA])
    assert len(a) == len(b) > 0 and np.array_equal(a.tag, b.tag) and np.array_equal(a.stamp_ns, b.stamp_ns)
    assert list(b.frames_ns) == ref["stamps"]
    if kind == "ros2":
        assert np.array_equal(a.corners_uv, b.corners_uv) and b.notes == ()
    else:  # the poses are the truth; apriltag_msgs' corners carry the fixture's 0.05 px noise
        assert np.max(np.abs(a.corners_uv - b.corners_uv)) < 0.3
        assert b.notes == (f"cam0, cam1: {POSE_CORNERS_NOTE}",)


def test_apriltag_ros_needs_the_camera_models(tmp_path: Path) -> None:
    write_problem(tmp_path, n_stamps=2, kind="apriltag_ros")
    with pytest.raises(VisposeError, match=r"message 1 on /cam0/tags .* need the camera.s calibration"):
        load_bag_detections(_bag(tmp_path, "apriltag_ros"), TOPICS, NAMES)


@pytest.mark.parametrize("kind", ["ros2", "apriltag_ros"])
def test_a_bag_of_each_type_solves_to_the_truth(tmp_path: Path, capsys, kind: str) -> None:
    truth = write_problem(tmp_path / "p", n_stamps=24, kind=kind)
    folder, out = tmp_path / "p", tmp_path / "out"
    args = ["tagslam", "--tagslam-config", str(folder / "tagslam.yaml"), "--cameras", str(folder / "cameras.yaml")]
    args += ["--camera-poses", str(folder / "camera_poses.yaml"), "--bag", str(_bag(folder, kind)), "-o", str(out)]
    assert cli_main(args) == 0
    summary = capsys.readouterr().out
    assert "posed 24" in summary
    line = next(ln for ln in summary.splitlines() if ln.startswith("bag: "))
    assert (POSE_CORNERS_NOTE in line) == (kind == "apriltag_ros")
    from vispose.tagslam.tum import load_tum

    ours = load_tum(out / "trajectory_rig.tum")
    pos = [np.linalg.norm(ours[s][:3, 3] - T[:3, 3]) for s, T in truth["map_T_rig"].items()]
    ang = [np.degrees(rotation_angle(ours[s][:3, :3], T[:3, :3])) for s, T in truth["map_T_rig"].items()]
    assert np.median(pos) < 0.005 and np.median(ang) < 0.3


def _pnp_corners(uv: np.ndarray, size: float) -> np.ndarray:
    """What apriltag_ros does with detected corners (cv2.solvePnP, iterative, on the undistorted
    corners), then what the reader does with its pose (project the tag's corners)."""
    import cv2

    rays = CAMERA.unproject(uv)
    obj = tag_corners_tagslam(size)
    _, rv, tv = cv2.solvePnP(obj, rays[:, :2] / rays[:, 2:3], np.eye(3), None, flags=cv2.SOLVEPNP_ITERATIVE)
    R, _ = cv2.Rodrigues(rv)
    return CAMERA.project(obj @ R.T + tv.ravel())


def test_corners_from_poses_are_as_close_as_the_summary_says() -> None:
    """The measurement behind POSE_CORNERS_NOTE: 960 tag views of the fixture's scene, corners
    with 0.5 px noise, posed as apriltag_ros poses them, projected back. A pose's 6 numbers fit
    the 8 corner coordinates, so the synthetic corners lie sqrt(2/8) of the noise from the
    detected ones; without noise they are exact."""
    rng = np.random.default_rng(1)
    views = [d for map_T_rig in rig_path(60) for c in (0, 1) for d in camera_detections(map_T_rig @ _cam(c), rng, 0.0)]
    assert len(views) > 500
    for sigma in (0.0, 0.5):
        sq = []
        for _, uv_true, _, size in views:
            uv = uv_true + rng.normal(0, sigma, uv_true.shape)
            sq.append(np.sum((_pnp_corners(uv, size) - uv) ** 2, axis=1))
        rms = float(np.sqrt(np.mean(np.concatenate(sq))))
        if sigma == 0.0:
            assert rms < 1e-6
        else:
            stated = float(re.search(r"0\.5 px corner noise: ([0-9.]+) px RMS", POSE_CORNERS_NOTE).group(1))
            assert abs(rms - stated) < 0.03, (rms, stated)
            assert abs(rms - sigma * np.sqrt(2) * np.sqrt(2 / 8)) < 0.03


def _cam(c: int) -> np.ndarray:
    from tagslam_bag_fixtures import RIG_T_CAM1

    return RIG_T_CAM1 if c == 1 else np.eye(4)


def test_an_apriltag_ros_bundle_is_dropped_and_counted(tmp_path: Path) -> None:
    """A bundle (several ids, one pose) cannot be split into tags: dropped, counted; the
    single-tag detections of the same message are kept."""
    truth = write_problem(tmp_path / "p", n_stamps=2, kind="apriltag_ros")
    ns, c, dets = truth["messages"][0]
    bag = tmp_path / "bundle.bag"
    write_bag(bag, "apriltag_ros", [(ns, c, dets)])
    single = load_bag_detections(bag, TOPICS[:1], NAMES[:1], [CAMERA])
    store = typestore()
    from rosbags.rosbag1 import Writer
    from tagslam_bag_fixtures import _tag, array_message

    tags = [_tag(store, "apriltag_ros", t, uv, T_, s, ns) for t, uv, T_, s in dets]
    tags[0].id, tags[0].size = np.array([10, 11, 12], dtype=np.int32), np.array([0.1, 0.1, 0.1])
    bag2 = tmp_path / "bundle2.bag"
    with Writer(bag2) as w:
        conn = w.add_connection("/cam0/tags", "apriltag_ros/msg/AprilTagDetectionArray", typestore=store)
        msg = array_message(store, "apriltag_ros", ns, "cam0", tags)
        w.write(conn, ns, store.serialize_ros1(msg, "apriltag_ros/msg/AprilTagDetectionArray"))
    det = load_bag_detections(bag2, TOPICS[:1], NAMES[:1], [CAMERA])
    assert len(det) == len(single) - 1 and det.dropped == ((BUNDLE, 1),) and det.read == len(single)
    assert f"{len(single)} tag detections read, 1 {BUNDLE}; {len(det)} passed on" in det.line()


def test_tag_ids_above_1023_are_not_duplicates_of_another_camera(tmp_path: Path) -> None:
    """The duplicate check keyed stamp * 4096 + camera * 1024 + tag: tag 1024 of cam0 collided with
    tag 0 of cam1 (and real stamps overflowed int64); both were dropped as 'seen twice'."""
    cfg_text = "default_body: w\nbodies:\n - w: {is_static: true, default_tag_size: 0.1, type: simple}\n - rig: {is_static: false, type: simple}\n"
    (tmp_path / "tagslam.yaml").write_text(cfg_text)
    cfg = load_tagslam_config(tmp_path / "tagslam.yaml")
    write_problem(tmp_path / "p", n_stamps=1)
    cams = load_rig_cameras(tmp_path / "p" / "cameras.yaml")
    stamp = 1_600_000_000_123_456_789
    corners = np.tile(np.array([[100.0, 100.0], [140.0, 100.0], [140.0, 140.0], [100.0, 140.0]]), (2, 1, 1))
    det = BagDetections(
        ("cam0", "cam1"),
        np.array([stamp, stamp]),
        np.array([0, 1]),
        np.array([1024, 0]),
        np.zeros(2, dtype=np.int64),
        corners,
        np.array([stamp]),
    )
    from vispose.tagslam.bodies import DropReport

    rep = DropReport()
    keep, _ = _keep_mask(det, cfg, cams, rep)
    assert rep.duplicate == 0 and keep.tolist() == [True, True]
