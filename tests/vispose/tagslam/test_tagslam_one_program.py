"""Tag SLAM is one program: the image-folder front-end (a tags file, one camera) and the bag
front-end (tagslam.yaml + cameras.yaml + camera_poses.yaml + a bag) build the same problem for the
same observations, and the one solver gives them the same camera poses."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import (
    CAMERA,
    T0_NS,
    TAGS_TS,
    camera_detections,
    camera_pose_yaml,
    camera_yaml,
    rig_path,
    static_map_body,
    write_bag,
)

from vispose.tagslam.api import TagSlamOptions, solve_observations
from vispose.tagslam.config import load_tags_config
from vispose.tagslam.observations import make_observations
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.transforms import rotation_angle

#: One static body holding the map (tag 0 placed, tags 1-3 free on it) and a moving rig: read as
#: TagSLAM's config by the bag front-end and as the tags file by the folder front-end.
CONFIG = (
    "tagslam_parameters:\n  pixel_noise: 1.0\ndefault_body: map\nbodies:\n"
    + static_map_body("map", "1.0e-6", "1.0e-6")
    + " - rig:\n     is_static: false\n     type: simple\n"
)

CAMERAS = camera_yaml("cam0")

#: the camera is the rig (a fixed identity extrinsic, as the folder front-end has it)
CAMERA_POSES = camera_pose_yaml("cam0", "1.0e7")

N_STAMPS = 16


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    """The files of both front-ends and the per-stamp detections ``(tag, corners uv, ...)`` of
    one camera moving along the fixtures' rig path over tags 0-3 (0.1 px noise)."""
    folder = tmp_path_factory.mktemp("one_program")
    for name, text in (("tagslam.yaml", CONFIG), ("cameras.yaml", CAMERAS), ("camera_poses.yaml", CAMERA_POSES)):
        (folder / name).write_text(text)
    rng = np.random.default_rng(5)
    per_stamp = []
    for map_T_cam in rig_path(N_STAMPS):
        dets = [d for d in camera_detections(map_T_cam, rng, 0.1) if d[0] in TAGS_TS]
        per_stamp.append(dets)
    assert all(len(d) >= 2 for d in per_stamp)
    messages = [(T0_NS + i * 100_000_000, 0, dets) for i, dets in enumerate(per_stamp)]
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    return folder, per_stamp


def _folder_front_end(folder: Path, per_stamp: list) -> dict[int, np.ndarray]:
    """The folder front-end on the same corners: the config read as the tags file, frame i = stamp i.
    TagSLAM's corner order in TagSLAM's tag frame is our order in ours (the frames differ by 180
    degrees about x), so the bag's corners are the folder's as they are."""
    rows = [(i, t, size, uv) for i, dets in enumerate(per_stamp) for t, uv, _, size in dets]
    frame, tag = np.array([r[0] for r in rows]), np.array([r[1] for r in rows])
    size, corners = np.array([r[2] for r in rows]), np.stack([r[3] for r in rows])
    obs, bad = make_observations(frame, tag, size, corners, CAMERA)
    assert bad == 0
    cfg = load_tags_config(folder / "tagslam.yaml")
    _, graph = solve_observations(obs, CAMERA, cfg, TagSlamOptions())
    return graph.world_T_cam


@pytest.mark.slow
def test_both_front_ends_give_the_same_camera_poses(scene) -> None:
    folder, per_stamp = scene
    folder_T = _folder_front_end(folder, per_stamp)
    run = run_tagslam_bag(
        folder / "tagslam.yaml",
        folder / "cameras.yaml",
        folder / "camera_poses.yaml",
        folder / "tag_detections.bag",
        None,
        BagOptions(robust=True),  # the folder's loop: Huber, observations above 3 px rejected
    )
    bag_T = {s: T @ run.result.state.rig_T_cam[0] for s, T in run.map_T_rig.items()}
    assert sorted(folder_T) == sorted(bag_T) == list(range(N_STAMPS))
    dpos = max(float(np.linalg.norm(folder_T[s][:3, 3] - bag_T[s][:3, 3])) for s in bag_T)
    dang = max(rotation_angle(folder_T[s][:3, :3], bag_T[s][:3, :3]) for s in bag_T)
    truth = rig_path(N_STAMPS)
    err = max(float(np.linalg.norm(folder_T[s][:3, 3] - truth[s][:3, 3])) for s in bag_T)
    assert err < 0.02, err  # a real solve (0.1 px noise), not two copies of the same wrong answer
    assert dpos < 1e-8 and dang < 1e-8, (dpos, dang)
