"""Unsynchronized cameras: TagSLAM's ``use_approximate_sync`` (vispose.tagslam.sync), and a camera
none of whose observations can be used is an error naming why (vispose.tagslam.rig_unused)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import RIG_T_CAM1, write_problem

from vispose.errors import VisposeError
from vispose.tagslam.bag import BagDetections
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.sync import approximate_sync
from vispose.transforms import rotation_angle


def _det(cams: list[int], stamps: list[int], frames: list[list[int]]) -> BagDetections:
    n = len(cams)
    return BagDetections(
        ("cam0", "cam1"),
        np.array(stamps, dtype=np.int64),
        np.array(cams, dtype=np.int64),
        np.arange(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.zeros((n, 4, 2)),
        np.array(sorted({s for f in frames for s in f}), dtype=np.int64),
        read=n,
        camera_frames=tuple(np.array(f, dtype=np.int64) for f in frames),
    )


def test_messages_go_to_the_nearest_lead_stamp_once() -> None:
    lead = [1000, 2000, 3000, 4000]
    # cam1: 2010 and 2040 both nearest 2000 (2010 kept), 10000 too far (> 500), 990 -> 1000
    det = _det([0, 1, 1, 1, 1], [2000, 990, 2010, 2040, 10000], [lead, [990, 2010, 2040, 10000]])
    out = approximate_sync(det)
    assert out.stamp_ns.tolist() == [2000, 1000, 2000] and out.camera.tolist() == [0, 1, 1]
    assert out.tag.tolist() == [0, 1, 2]
    assert out.frames_ns.tolist() == lead and out.camera_frames[1].tolist() == [1000, 2000]
    ((why, n),) = out.dropped
    assert n == 2 and "use_approximate_sync" in why
    assert out.read == len(out) + n  # every detection accounted for


def _problem(tmp_path: Path, sync: bool) -> Path:
    folder = tmp_path / "p"
    write_problem(folder, n_stamps=12, cam1_offset_ns=20_000_000)
    if sync:
        cfg = folder / "tagslam.yaml"
        cfg.write_text(
            cfg.read_text().replace("tagslam_parameters:\n", "tagslam_parameters:\n  use_approximate_sync: true\n")
        )
    return folder


def _run(folder: Path):
    return run_tagslam_bag(
        folder / "tagslam.yaml",
        folder / "cameras.yaml",
        folder / "camera_poses.yaml",
        folder / "tag_detections.bag",
        None,
        BagOptions(covariances=False),
    )


def test_unsynchronized_camera_without_sync_is_an_error_naming_why(tmp_path: Path) -> None:
    with pytest.raises(VisposeError, match=r"none of camera cam1's .* extrinsic could not be initialised"):
        _run(_problem(tmp_path, sync=False))


@pytest.mark.slow
def test_approximate_sync_uses_every_observation(tmp_path: Path) -> None:
    run = _run(_problem(tmp_path, sync=True))
    assert len(run.map_T_rig) == 12 and all(u.all() for u in run.result.used)
    assert "observations not used" not in run.summary() and " nan" not in run.summary()
    T = run.result.state.rig_T_cam[1]
    assert np.linalg.norm(T[:3, 3] - RIG_T_CAM1[:3, 3]) < 0.005
    assert np.degrees(rotation_angle(T[:3, :3], RIG_T_CAM1[:3, :3])) < 0.2


def test_stamps_posed_from_one_observation_are_counted(tmp_path: Path) -> None:
    from tagslam_bag_fixtures import write_bag

    folder = tmp_path / "p"
    truth = write_problem(folder, n_stamps=8)
    messages = list(truth["messages"])
    one, none = truth["stamps"][3], truth["stamps"][5]  # at one: cam0 sees only tag 0, cam1 nothing; at none: no tag
    messages = [(ns, c, dets if ns != one else [d for d in dets if d[0] == 0][: 1 - c]) for ns, c, dets in messages]
    messages = [(ns, c, dets if ns != none else []) for ns, c, dets in messages]
    (folder / "tag_detections.bag").unlink()
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    run = _run(folder)
    assert run.single_view_stamps() == 1
    assert "stamps posed from one tag observation: 1 " in run.summary()
    assert "stamps not posed, no tag in any camera: 1" in run.summary()
