"""Tags on the cameras' own body (issue #26 §2): TagSLAM's tag projection uses the pose of the
tag's body at the stamp, here the cameras' body, so such a tag moves with the cameras. A static
rig's tag at a pose on it is tied to the rig pose; a moving rig's tags are posed in the rig frame
(TagSLAM's "rig carries tags"). A camera that sees only such a tag (a tag on the camera mount)
gets its extrinsic from it; a rig tag without a pose is estimated in the rig frame. Synthetic bags
in TagSLAM's layout (tests/fixtures/tagslam_bag_fixtures)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import CONFIG, RIG_T_CAM1, T0_NS, TAGS_TS, pose_yaml, rig_path, write_bag, write_problem
from test_tagslam_moving_bodies import _seen

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tag_model import TAGSLAM_R_APRILTAG
from vispose.transforms import make_T, matrix_to_rotvec, rotation_angle, rotvec_to_matrix

_MAP_T_RIG = rig_path(8)[0]
#: tag 40 on the cameras' body, 0.4 m before cam1 and facing it (TagSLAM's tag frame)
_RIG_T_40 = RIG_T_CAM1 @ make_T(rotvec_to_matrix([np.pi + 0.2, 0.1, 0.3]), [0.02, -0.01, 0.4])
#: tag 41 on the moving rig, listed without a pose, before cam0 (the rig frame)
_RIG_T_41 = make_T(rotvec_to_matrix([np.pi - 0.25, 0.15, -0.2]), [-0.04, 0.03, 0.45])


def _pose(indent: int, T: np.ndarray) -> str:
    """A tight ``pose:`` block at ``T``, its first line indented by ``indent``."""
    rv, p = matrix_to_rotvec(T[:3, :3]).tolist(), T[:3, 3].tolist()
    return (
        pose_yaml(indent, "1.0e-6", "1.0e-6")
        .replace("position: {x: 0, y: 0, z: 0}", f"position: {{x: {p[0]!r}, y: {p[1]!r}, z: {p[2]!r}}}")
        .replace("rotation: {x: 0, y: 0, z: 0}", f"rotation: {{x: {rv[0]!r}, y: {rv[1]!r}, z: {rv[2]!r}}}")
    )


def _write(folder: Path, n: int, static: bool, rig_prior: bool) -> None:
    """The fixture's room (tag 0 known) and cameras; the cameras' body lists tag 40 at
    ``_RIG_T_40``; cam0 (extrinsic given) sees the room's tags, cam1 (estimated) only tag 40."""
    write_problem(folder, n_stamps=2)  # cameras.yaml, camera_poses.yaml
    (folder / "tag_detections.bag").unlink()
    rig = f" - rig:\n     is_static: {'true' if static else 'false'}\n     type: simple\n"
    rig += _pose(5, _MAP_T_RIG) if rig_prior else ""
    rig += "     tags:\n       - id: 40\n         size: 0.1\n" + _pose(9, _RIG_T_40)
    rig += "" if static else "       - id: 41\n         size: 0.1\n"
    (folder / "tagslam.yaml").write_text(CONFIG.split(" - board:")[0] + rig)
    rng = np.random.default_rng(13)
    messages = []
    for i in range(n):
        ns = T0_NS + i * 100_000_001
        map_T_rig = _MAP_T_RIG if static else rig_path(n)[i]
        on_rig = {} if static else {41: (map_T_rig @ _RIG_T_41, 0.1)}
        messages.append((ns, 0, _seen(map_T_rig, {**TAGS_TS, **on_rig}, rng, 0.05)))
        messages.append((ns, 1, _seen(map_T_rig @ RIG_T_CAM1, {40: (map_T_rig @ _RIG_T_40, 0.1)}, rng, 0.05)))
    assert all(len(dets) == 1 for _, c, dets in messages if c == 1)  # cam1 sees tag 40 at every stamp
    write_bag(folder / "tag_detections.bag", "ros1", messages)


def _run(folder: Path):
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    return run_tagslam_bag(*args, folder / "tag_detections.bag", None, BagOptions(covariances=False))


@pytest.mark.parametrize("rig_prior", [False, True])
def test_tag_on_the_static_camera_mount_places_the_camera_that_sees_it(tmp_path: Path, rig_prior: bool) -> None:
    _write(tmp_path / "p", 6, static=True, rig_prior=rig_prior)
    run = _run(tmp_path / "p")
    st = run.result.state
    assert all(u.all() for u in run.result.used)
    # cam1 sits 0.4 m behind the tag: its ~0.1 deg turn moves cam1 ~0.8 mm
    assert np.linalg.norm(st.rig_T_cam[1][:3, 3] - RIG_T_CAM1[:3, 3]) < 2e-3
    # one 0.1 m tag at 0.4 m holds its out-of-plane turn to ~0.1 deg at 0.05 px (6 views)
    assert np.degrees(rotation_angle(st.rig_T_cam[1][:3, :3], RIG_T_CAM1[:3, :3])) < 0.3
    map_T_rig = st.map_T_rig[min(st.map_T_rig)]
    k = run.static_bodies.index("rig")
    assert np.allclose(st.map_T_body[k], map_T_rig, atol=1e-4)  # the rig body is the cameras' pose
    map_T_40 = map_T_rig @ _RIG_T_40
    assert np.linalg.norm(st.map_T_tag[40][:3, 3] - map_T_40[:3, 3]) < 1e-4


def test_tags_on_a_moving_camera_rig_move_with_it(tmp_path: Path) -> None:
    """The rig moves along the fixture's path: tag 40 (given on the rig) places cam1, which sees
    nothing else; tag 41 (no pose) is estimated in the rig frame from cam0's views."""
    _write(tmp_path / "p", 8, static=False, rig_prior=False)
    run = _run(tmp_path / "p")
    st = run.result.state
    assert all(u.all() for u in run.result.used)
    assert np.linalg.norm(st.rig_T_cam[1][:3, 3] - RIG_T_CAM1[:3, 3]) < 1e-3
    assert np.degrees(rotation_angle(st.rig_T_cam[1][:3, :3], RIG_T_CAM1[:3, :3])) < 0.3
    assert 40 not in st.map_T_tag and 41 not in st.map_T_tag  # not static tags
    assert np.linalg.norm(st.body_T_tag[41][:3, 3] - _RIG_T_41[:3, 3]) < 1e-3
    want = _RIG_T_41[:3, :3] @ TAGSLAM_R_APRILTAG  # ours in AprilTag's tag frame
    assert np.degrees(rotation_angle(st.body_T_tag[41][:3, :3], want)) < 0.3
    # the rig posed at every stamp (the map turns ~0.4 deg about the one known tag: mm at 1.6 m)
    errors = [np.linalg.norm(st.map_T_rig[s][:3, 3] - T[:3, 3]) for s, T in zip(sorted(st.map_T_rig), rig_path(8))]
    assert len(st.map_T_rig) == 8 and float(np.median(errors)) < 0.01, errors


def test_the_free_map_anchor_is_never_a_tag_on_the_rig(tmp_path: Path) -> None:
    """No seen tag has a map pose (the room without one): the most-seen tag is put at the map's
    origin, and that must be a static tag; tag 40, on the moving rig and seen most (by both
    cameras), moves with the rig and cannot hold the map."""
    folder = tmp_path / "p"
    _write(folder, 8, static=False, rig_prior=False)
    head, rest = (folder / "tagslam.yaml").read_text().split(" - room:")
    room = " - room:\n     is_static: true\n     default_tag_size: 0.2\n     type: simple\n"
    (folder / "tagslam.yaml").write_text(head + room + " - rig:" + rest.split(" - rig:")[1])
    rng = np.random.default_rng(17)
    messages = []
    for i, map_T_rig in enumerate(rig_path(8)):
        ns = T0_NS + i * 100_000_001
        on_rig = {40: (map_T_rig @ _RIG_T_40, 0.1), 41: (map_T_rig @ _RIG_T_41, 0.1)}
        messages.append((ns, 0, _seen(map_T_rig, {**TAGS_TS, **on_rig}, rng, 0.05)))
        messages.append((ns, 1, _seen(map_T_rig @ RIG_T_CAM1, on_rig, rng, 0.05)))
    (folder / "tag_detections.bag").unlink()
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    run = _run(folder)
    assert run.anchor in TAGS_TS, run.anchor
    assert "map frame: free in the config (no seen tag has a known pose): tag 0 at the origin" in run.summary()
    assert all(u.all() for u in run.result.used)
    assert np.linalg.norm(run.result.state.rig_T_cam[1][:3, 3] - RIG_T_CAM1[:3, 3]) < 2e-3
