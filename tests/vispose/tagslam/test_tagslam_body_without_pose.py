"""A tag placed on a static body that has no pose prior (issue #26 §1, one problem model): both
front-ends estimate that body's map pose from the other tags (``RigProblem.tag_body``) and give
the same answer; the folder front-end used to refuse the tags file ("tag 1 has a pose on body
shelf, which has none").

Scene: the fixtures' static body ``map`` (tag 0 placed at its origin, tag 3 free on it), a static
body ``shelf`` with no pose carrying tags 1 and 2 at known places on it, one camera moving along the
fixtures' rig path (0.1 px noise)."""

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
from vispose.transforms import invert_T, make_T, matrix_to_rotvec, rotation_angle, rotvec_to_matrix

MAP_T_SHELF = make_T(rotvec_to_matrix([0.0, 0.1, 0.4]), [0.1, 0.2, 0.05])  # TagSLAM's map, unknown to the solve


def _tag_on_shelf(t: int) -> str:
    """The config entry of tag ``t`` at its true place on the shelf (TagSLAM's tag frame)."""
    shelf_T_tag = invert_T(MAP_T_SHELF) @ TAGS_TS[t][0]
    x, y, z = map(float, shelf_T_tag[:3, 3])
    rx, ry, rz = map(float, matrix_to_rotvec(shelf_T_tag[:3, :3]))
    return (
        f"       - id: {t}\n         size: 0.2\n         pose:\n"
        f"           position: {{x: {x!r}, y: {y!r}, z: {z!r}}}\n"
        f"           rotation: {{x: {rx!r}, y: {ry!r}, z: {rz!r}}}\n"
        "           position_noise: {x: 1.0e-4, y: 1.0e-4, z: 1.0e-4}\n"
        "           rotation_noise: {x: 1.0e-4, y: 1.0e-4, z: 1.0e-4}\n"
    )


CONFIG = (
    "tagslam_parameters:\n  pixel_noise: 1.0\ndefault_body: map\nbodies:\n"
    + static_map_body("map", "1.0e-6", "1.0e-6")
    + " - shelf:\n     is_static: true\n     type: simple\n     tags:\n"
    + _tag_on_shelf(1)
    + _tag_on_shelf(2)
    + " - rig:\n     is_static: false\n     type: simple\n"
)

N_STAMPS = 16


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list]:
    folder = tmp_path_factory.mktemp("body_without_pose")
    files = {
        "tagslam.yaml": CONFIG,
        "cameras.yaml": camera_yaml("cam0"),
        "camera_poses.yaml": camera_pose_yaml("cam0", "1.0e7"),
    }
    for name, text in files.items():
        (folder / name).write_text(text)
    rng = np.random.default_rng(5)
    per_stamp = [[d for d in camera_detections(T, rng, 0.1) if d[0] in TAGS_TS] for T in rig_path(N_STAMPS)]
    write_bag(folder / "tag_detections.bag", "ros1", [(T0_NS + i * 100_000_000, 0, d) for i, d in enumerate(per_stamp)])
    return folder, per_stamp


def test_the_folder_reader_keeps_the_tags_of_a_body_without_pose(scene) -> None:
    folder, _ = scene
    cfg = load_tags_config(folder / "tagslam.yaml")
    assert sorted(cfg.known) == [0]  # the shelf's tags are not known in the map: its pose is not
    assert {t: body for t, (body, _) in cfg.body_tags.items()} == {1: "shelf", 2: "shelf"}


@pytest.mark.slow
def test_both_front_ends_estimate_the_body_and_agree(scene) -> None:
    folder, per_stamp = scene
    rows = [(i, t, size, uv) for i, dets in enumerate(per_stamp) for t, uv, _, size in dets]
    obs, bad = make_observations(
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[2] for r in rows]),
        np.stack([r[3] for r in rows]),
        CAMERA,
    )
    assert bad == 0
    _, graph = solve_observations(obs, CAMERA, load_tags_config(folder / "tagslam.yaml"), TagSlamOptions())
    args = [folder / f for f in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    run = run_tagslam_bag(*args, None, BagOptions(robust=True))  # the folder's loop: Huber, rejection
    st = run.result.state
    assert sorted(graph.world_T_cam) == sorted(st.map_T_rig) == list(range(N_STAMPS))
    dpos = max(float(np.linalg.norm(graph.world_T_cam[s][:3, 3] - T[:3, 3])) for s, T in st.map_T_rig.items())
    dang = max(rotation_angle(graph.world_T_cam[s][:3, :3], T[:3, :3]) for s, T in st.map_T_rig.items())
    assert dpos < 1e-6 and dang < 1e-6, (dpos, dang)
    # the shelf's tags where the truth has them (the bag path's shelf pose too), not merely alike
    shelf = run.static_bodies.index("shelf")
    assert np.linalg.norm(st.map_T_body[shelf][:3, 3] - MAP_T_SHELF[:3, 3]) < 5e-3
    for t in (1, 2):
        want = TAGS_TS[t][0][:3, 3]
        assert np.linalg.norm(graph.world_T_tag[t][:3, 3] - want) < 5e-3, t
        assert np.linalg.norm(graph.world_T_tag[t][:3, 3] - st.map_T_tag[t][:3, 3]) < 1e-6, t
