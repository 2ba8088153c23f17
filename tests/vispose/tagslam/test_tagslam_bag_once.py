"""The bag is read once per run: the odometry (TagSLAM's odom_topic) comes out of the same pass
as the detections (vispose.tagslam.bag.load_bag_detections with odometry_topics), not from a
second opening and decompression of the bag."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import CONFIG, write_bag, write_problem

import vispose.tagslam.bag as bag_module
from vispose.errors import VisposeError
from vispose.tagslam.bag import load_bag_detections
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag

ODOM = '     odom_topic: "/rig/odom"\n     odom_acceleration: 1.0\n     odom_angular_acceleration: 1.0\n'
RIG = " - rig:\n     is_static: false\n     type: simple\n"


def _problem(tmp_path: Path, odometry: bool = True) -> tuple[Path, dict]:
    folder = tmp_path / "p"
    truth = write_problem(folder, n_stamps=6)
    (folder / "tagslam.yaml").write_text(CONFIG.replace(RIG, RIG + ODOM))
    map_T_rig: dict[int, np.ndarray] = truth["map_T_rig"]  # type: ignore[assignment]
    messages: list = truth["messages"]  # type: ignore[assignment]
    (folder / "tag_detections.bag").unlink()
    write_bag(folder / "tag_detections.bag", "ros1", messages, odometry=list(map_T_rig.items()) if odometry else [])
    return folder, truth


def _run(folder: Path):
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    return run_tagslam_bag(*args, folder / "tag_detections.bag", None, BagOptions(covariances=False))


def test_a_run_with_odometry_opens_the_bag_once(tmp_path: Path, monkeypatch) -> None:
    folder, _ = _problem(tmp_path)
    opened = []
    real = bag_module.open_bag

    def counting(path, *a, **k):
        opened.append(Path(path).name)
        return real(path, *a, **k)

    monkeypatch.setattr(bag_module, "open_bag", counting)
    run = _run(folder)
    assert opened == ["tag_detections.bag"]
    assert "odometry: 6 messages on /rig/odom, 6 at a stamp of the solve" in run.summary()


def test_the_odometry_read_with_the_detections(tmp_path: Path) -> None:
    folder, truth = _problem(tmp_path)
    bag = folder / "tag_detections.bag"
    topics, names = ["/cam0/tags", "/cam1/tags"], ["cam0", "cam1"]
    with_odom = load_bag_detections(bag, topics, names, odometry_topics=["/rig/odom"])
    plain = load_bag_detections(bag, topics, names)
    assert plain.odometry == {} and len(plain) == len(with_odom) and plain.line() == with_odom.line()
    ns, poses = with_odom.odometry["/rig/odom"]
    assert ns.tolist() == truth["stamps"]
    np.testing.assert_allclose(poses, np.stack([truth["map_T_rig"][s] for s in truth["stamps"]]), atol=1e-9)


def test_odometry_topic_of_another_type_is_one_error(tmp_path: Path) -> None:
    folder, _ = _problem(tmp_path)
    with pytest.raises(VisposeError, match=r"/cam1/tags carries apriltag_msgs/ApriltagArrayStamped, not nav_msgs/Odom"):
        load_bag_detections(folder / "tag_detections.bag", ["/cam0/tags"], ["cam0"], odometry_topics=["/cam1/tags"])


def test_odometry_topic_absent_names_it(tmp_path: Path) -> None:
    folder, _ = _problem(tmp_path, odometry=False)
    with pytest.raises(VisposeError, match="no nav_msgs/Odometry messages on /rig/odom") as err:
        _run(folder)
    assert "odom_topic" in str(err.value)
