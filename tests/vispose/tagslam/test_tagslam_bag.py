"""TagSLAM's inputs without the real data: a bag, tagslam.yaml, cameras.yaml and camera_poses.yaml
written here (tests/fixtures/tagslam_bag_fixtures.py), solved and compared with the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import BOARD_T, RIG_T_CAM1, write_problem

from vispose.cli import main as cli_main
from vispose.errors import VisposeError
from vispose.tagslam.bag import load_bag_detections
from vispose.tagslam.rig_files import Extrinsic, load_camera_poses, save_camera_poses
from vispose.tagslam.tagslam_config import load_tagslam_config, parse_stamp_ns
from vispose.tagslam.tum import format_stamp, load_tum, save_tum
from vispose.transforms import make_T, rotation_angle, rotvec_to_matrix


@pytest.fixture(scope="module")
def problem(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    folder = tmp_path_factory.mktemp("bag")
    return folder, write_problem(folder, n_stamps=24)


@pytest.mark.slow
def test_bag_solve_recovers_the_truth(problem, tmp_path: Path, capsys) -> None:
    folder, truth = problem
    out = tmp_path / "out"
    args = ["tagslam", "--tagslam-config", str(folder / "tagslam.yaml"), "--cameras", str(folder / "cameras.yaml")]
    args += ["--camera-poses", str(folder / "camera_poses.yaml"), "--bag", str(folder / "tag_detections.bag")]
    assert cli_main([*args, "-o", str(out)]) == 0
    summary = capsys.readouterr().out
    assert "posed 24" in summary and "extrinsics estimated: cam1" in summary
    ignored = next(ln for ln in summary.splitlines() if ln.startswith("ignored settings: "))
    assert "tagslam_parameters.optimizer_mode" in ignored and "tagslam_parameters.minimum_viewing_angle" not in ignored
    assert "pixel_noise" not in ignored
    lines = (out / "trajectory_rig.tum").read_text().splitlines()
    assert [ln.split()[0] for ln in lines] == [format_stamp(s) for s in truth["stamps"]]
    ours = load_tum(out / "trajectory_rig.tum")
    pos = [np.linalg.norm(ours[s][:3, 3] - T[:3, 3]) for s, T in truth["map_T_rig"].items()]
    ang = [np.degrees(rotation_angle(ours[s][:3, :3], T[:3, :3])) for s, T in truth["map_T_rig"].items()]
    assert np.median(pos) < 0.005 and np.median(ang) < 0.3
    ex = load_camera_poses(out / "camera_poses.yaml")
    assert set(ex) == {"cam0", "cam1"}
    assert np.linalg.norm(ex["cam1"].rig_T_cam[:3, 3] - RIG_T_CAM1[:3, 3]) < 0.005
    assert np.max(ex["cam1"].sigmas) < 0.01  # estimated: its marginal, not the 1e-6 of cam0
    poses = load_tagslam_config(out / "poses.yaml")  # what we write loads as a TagSLAM config
    board = poses.body("board")
    assert sorted(board.tags) == [10, 11, 12, 13] and board.pose is not None
    assert np.linalg.norm(board.pose.T[:3, 3] - BOARD_T[:3, 3]) < 0.01
    corners = (out / "tag_corners.txt").read_text().splitlines()
    assert not corners[0].startswith("#") and len(corners[0].split()) == 6
    assert corners[0].split()[0] in {format_stamp(s) for s in truth["stamps"]}
    errors = (out / "error_map.txt").read_text().splitlines()
    assert any("proj:cam1-tag:" in e for e in errors) and not errors[0].startswith("#")


def test_bag_reader_and_errors(problem, tmp_path: Path) -> None:
    folder, truth = problem
    det = load_bag_detections(folder / "tag_detections.bag", ["/cam0/tags", "/cam1/tags"], ["cam0", "cam1"])
    assert list(det.frames_ns) == truth["stamps"] and det.corners_uv.shape[1:] == (4, 2)
    with pytest.raises(VisposeError, match=r"no messages on /nope.*check each camera.s tagtopic"):
        load_bag_detections(folder / "tag_detections.bag", ["/nope"], ["cam0"])
    bad = tmp_path / "x.bag"
    bad.write_text("not a bag")
    with pytest.raises(VisposeError, match="not a readable ROS1 bag"):
        load_bag_detections(bad, ["/cam0/tags"], ["cam0"])
    with pytest.raises(VisposeError, match="cannot decompress"):
        load_bag_detections(tmp_path / "x.bag.bz2" if (tmp_path / "x.bag.bz2").write_text("zz") else bad, ["/a"], ["c"])


def _config(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "tagslam.yaml"
    p.write_text(text)
    return p


def test_boards_and_staggered_boards(tmp_path: Path) -> None:
    text = """bodies:
 - b:
     is_static: true
     type: board
     board: {tag_start_id: 6, tag_size: 0.1, tag_spacing: 0.25, tag_rows: 2, tag_columns: 3}
 - s:
     is_static: true
     type: staggered_board
     board: {tag_start_id: 20, tag_size: 0.1, tag_spacing: 0.5, tag_rows: 3, tag_columns: 3}
 - rig: {is_static: false, type: simple}
"""
    text = text.replace("type: staggered_board\n     board:", "type: staggered_board\n     staggered_board:")
    cfg = load_tagslam_config(_config(tmp_path, text))
    b = cfg.body("b")
    assert sorted(b.tags) == [6, 7, 8, 9, 10, 11]
    centre = b.tags[10].body_T_tag.T[:3, 3]  # row 1, column 1: TagSLAM's (col, row) * size * (1 + spacing)
    assert np.allclose(centre, [0.125, 0.125, 0.0])
    s = cfg.body("s")  # rows alternate columns 0, 2 / 1 / 0, 2, y going down
    assert sorted(s.tags) == [20, 21, 22, 23, 24]
    assert np.allclose(s.tags[22].body_T_tag.T[:3, 3], [0.15, -0.15, 0.0])
    assert cfg.body_of_tag(99) is None  # no default_body: unlisted ids belong to nobody


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ("{is_static: true, type: cylinder}", "body type 'cylinder' is not supported"),
        ("{type: simple}", "is_static: missing key"),
        (
            "{is_static: false, type: simple, pose: {position: {x: 0}, rotation: {x: 0}}}",
            "a moving body cannot have a pose prior",
        ),
        ("{is_static: true, type: board, board: {tag_start_id: 1}}", "tag_size: missing key"),
    ],
)
def test_config_errors_are_one_line(tmp_path: Path, body: str, message: str) -> None:
    p = _config(tmp_path, f"bodies:\n - x: {body}\n")
    with pytest.raises(VisposeError, match=message) as exc:
        load_tagslam_config(p)
    assert str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_squash_remap_and_measurements(tmp_path: Path) -> None:
    text = """default_body: w
bodies:
 - w: {is_static: true, default_tag_size: 0.1, type: simple}
squash:
  - time: "1533224423.510462496"
    tags: [26]
tag_id_remap:
  - id: 20
    remaps:
      - {remap_id: 420, camera: cam0, start_time: 1530000000.0, end_time: "1533224459.556192840"}
distance_measurements:
  - d1: {tag1: 1, tag2: 2, corner1: 0, corner2: 3, distance: 2.0, noise: 0.001}
plane_measurements:
  - p1: {tags: [3, 4], distance: 0.0, noise: 0.01, direction: [0.0, 0.0, 1.0]}
"""
    cfg = load_tagslam_config(_config(tmp_path, text))
    assert cfg.squash == {1533224423510462496: frozenset({26})}
    assert cfg.remap(20, "cam0", 1533224459556192840) == 420 and cfg.remap(20, "cam1", 1533224459556192840) == 20
    assert cfg.remap(20, "cam0", 1533224459556192841) == 20
    kinds = [(m.kind, m.tags, m.corners) for m in cfg.measurements]
    assert kinds == [("distance", (1, 2), (0, 3)), ("coordinate", (3,), (-1,)), ("coordinate", (4,), (-1,))]
    assert cfg.tag_size(7) == 0.1 and cfg.body_of_tag(7).name == "w"


def test_tum_and_camera_poses_round_trip(tmp_path: Path) -> None:
    T = make_T(rotvec_to_matrix([0.1, -0.2, 0.3]), [1.0, 2.0, 3.0])
    save_tum(tmp_path / "t.tum", {1_530_733_607_018_506_167: T, 5: np.eye(4)})
    text = (tmp_path / "t.tum").read_text().splitlines()
    assert text[0].startswith("0.000000005 ") and text[1].startswith("1530733607.018506167 ")
    back = load_tum(tmp_path / "t.tum")
    assert np.allclose(back[1_530_733_607_018_506_167], T, atol=1e-8)
    assert parse_stamp_ns("1530733607.018506167") == 1_530_733_607_018_506_167
    R = np.triu(np.arange(1.0, 37.0).reshape(6, 6)) + np.eye(6) * 100
    save_camera_poses(tmp_path / "c.yaml", {"cam3": Extrinsic(T, R)})
    ex = load_camera_poses(tmp_path / "c.yaml")["cam3"]
    assert np.allclose(ex.rig_T_cam, T, atol=1e-7) and np.allclose(ex.sqrt_info, R)
