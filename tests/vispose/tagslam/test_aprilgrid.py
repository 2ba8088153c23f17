"""Kalibr aprilgrids (vispose.tagslam.aprilgrid): aprilgrid.yaml, the board's geometry, the
aprilgrid detector on synthetic fisheye frames and on real TUM VI frames, ``--aprilgrid`` for
``vispose detect`` and ``vispose tagslam``, and the one-line hint when the plain detector looks
at an aprilgrid."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import aprilgrid_fixtures as AF
import cv2
import numpy as np
import pytest
import tagslam_fixtures as F
import yaml
from paths import DATA, REALDATA

from vispose.camera.files import load_camera
from vispose.camera.files.kalibr import save_camera_kalibr
from vispose.errors import VisposeError
from vispose.sequence import load_image
from vispose.tagslam.aprilgrid import AprilGrid, code_check, detect_grid_tags, grid_tag_count, load_aprilgrid
from vispose.tagslam.config import load_tags_config
from vispose.tagslam.detect import aprilgrid_hint, detect_images
from vispose.tagslam.detector import DetectorSettings, TagDetector
from vispose.transforms import invert_T, pose7_to_T, rotation_angle

GRIDS = REALDATA / "aprilgrid"
TUM_VI = DATA / "calibrations" / "tum_vi_orbslam3.yaml"
#: A small board with a code offset (ids 10..29), tags of 6 cm with 1.8 cm gaps.
GRID = AprilGrid(5, 4, 0.06, 0.3, 10)
KALIBR_YAML = "target_type: 'aprilgrid'\ntagCols: 6\ntagRows: 6\ntagSize: 0.088\ntagSpacing: 0.3\n"


def _write(tmp_path: Path, text: str, name: str = "aprilgrid.yaml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ------------------------------------------------------------------------------------------------
# aprilgrid.yaml
# ------------------------------------------------------------------------------------------------


def test_reads_kalibrs_aprilgrid_yaml(tmp_path):
    grid = load_aprilgrid(_write(tmp_path, KALIBR_YAML))
    assert (grid.cols, grid.rows, grid.size, grid.spacing, grid.code_offset) == (6, 6, 0.088, 0.3, 0)
    assert list(grid.ids) == list(range(36))
    offset = load_aprilgrid(_write(tmp_path, KALIBR_YAML + "codeOffset: 36\n"))
    assert list(offset.ids) == list(range(36, 72))


@pytest.mark.parametrize(
    ("text", "key", "words"),
    [
        (KALIBR_YAML.replace("tagSize: 0.088\n", ""), "tagSize", "missing key"),
        (KALIBR_YAML.replace("0.088", "88"), "tagSize", "outside"),
        (KALIBR_YAML.replace("tagSpacing: 0.3", "tagSpacing: 2.6"), "tagSpacing", "ratio"),
        (KALIBR_YAML.replace("tagSpacing: 0.3", "tagSpacing: 0"), "tagSpacing", "ratio"),
        (KALIBR_YAML.replace("tagCols: 6", "tagCols: 0"), "tagCols", "number of tags"),
        (KALIBR_YAML.replace("tagRows: 6", "tagRows: 2.5"), "tagRows", "number of tags"),
        (KALIBR_YAML.replace("'aprilgrid'", "'checkerboard'"), "target_type", "not an aprilgrid"),
        (KALIBR_YAML + "codeOffset: -1\n", "codeOffset", "tag id"),
        (KALIBR_YAML + "codeOffset: 560\n", "tagCols", "587"),
        (KALIBR_YAML + "tagFamily: t36h11\n", "tagFamily", "unknown key"),
        ("- 6\n- 6\n", None, "mapping"),
    ],
)
def test_malformed_aprilgrid_yaml_is_one_line(tmp_path, text, key, words):
    p = _write(tmp_path, text)
    with pytest.raises(VisposeError) as exc:
        load_aprilgrid(p)
    message = str(exc.value)
    assert "\n" not in message and str(p) in message and words in message
    assert key is None or key in message


def test_malformed_aprilgrid_yaml_exits_2_from_the_command(tmp_path, capsys):
    from vispose.cli import main

    bad = _write(tmp_path, KALIBR_YAML.replace("0.3", "30"))
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images" / "0.png"), np.full((32, 32), 200, np.uint8))
    save_camera_kalibr(tmp_path / "cam.yaml", load_camera(TUM_VI))
    argv = ["tagslam", "--images", str(tmp_path / "images"), "--camera", str(tmp_path / "cam.yaml")]
    assert main([*argv, "--aprilgrid", str(bad), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tagSpacing" in err and "Traceback" not in err
    good = _write(tmp_path, KALIBR_YAML, "good.yaml")
    tags = _write(tmp_path, "default_tag_size: 0.1\nanchor: {id: 0}\n", "tags.yaml")
    assert main([*argv, "--aprilgrid", str(good), "--tags", str(tags), "-o", str(tmp_path / "out")]) == 2
    assert "exclude each other" in capsys.readouterr().err


def test_a_kalibr_target_given_as_tags_points_at_aprilgrid(tmp_path):
    with pytest.raises(VisposeError, match="--aprilgrid"):
        load_tags_config(_write(tmp_path, KALIBR_YAML))


# ------------------------------------------------------------------------------------------------
# board geometry
# ------------------------------------------------------------------------------------------------


def test_board_layout_is_kalibrs():
    """Tag (r, c) is id offset + r cols + c; its corners in our order are Kalibr's grid points
    baseId, +1, +cols+1, +cols (the corner nearest the origin first, then along x, then y)."""
    grid = AprilGrid(4, 3, 0.05, 0.25, 7)
    pitch = 1.25 * 0.05
    for tid in grid.ids:
        r, c = grid.cell(tid)
        assert tid == 7 + r * 4 + c
        x0, y0 = pitch * c, pitch * r
        want = [[x0, y0, 0], [x0 + 0.05, y0, 0], [x0 + 0.05, y0 + 0.05, 0], [x0, y0 + 0.05, 0]]
        np.testing.assert_allclose(grid.corners_board(tid), want, atol=1e-12)
        T = grid.board_T_tag(tid)
        np.testing.assert_allclose(T[:3, :3], np.diag([1.0, -1.0, -1.0]))  # tag z into the face = board -z
    with pytest.raises(VisposeError, match="not on the board"):
        grid.cell(6)


def test_board_is_the_tag_maps_anchor():
    cfg = GRID.tag_config()
    assert cfg.aprilgrid and cfg.anchor_id == 10 and set(cfg.known) == set(GRID.ids)
    assert cfg.size_of(12) == 0.06 and cfg.size_of(9) is None and cfg.size_of(30) is None  # other ids: ignored
    np.testing.assert_allclose(cfg.known[16].world_T_tag, GRID.board_T_tag(16))


# ------------------------------------------------------------------------------------------------
# detection on synthetic fisheye frames
# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def views():
    cam = load_camera(TUM_VI)
    poses = AF.board_views(GRID, 3, 0.3)
    return cam, poses, [AF.render_board(cam, T, GRID) for T in poses]


def test_detects_every_tag_in_our_corner_order(views):
    cam, poses, images = views
    for T, img in zip(poses, images):
        found = detect_grid_tags(img)
        assert sorted(t.tag_id for t in found) == list(GRID.ids)
        cam_T = invert_T(T)
        err = np.concatenate(
            [
                np.linalg.norm(
                    t.corners_uv - cam.project(GRID.corners_board(t.tag_id) @ cam_T[:3, :3].T + cam_T[:3, 3]), axis=1
                )
                for t in found
            ]
        )
        # a corner or two where the package's quad was off keeps its error (cornerSubPix stays there)
        assert np.median(err) < 0.2 and np.percentile(err, 95) < 0.4 and err.max() < 3.0, (np.median(err), err.max())
        assert np.count_nonzero(err > 0.5) <= 2
        assert all(t.hamming == 0 for t in found) and sum(t.margin > 30 for t in found) >= len(found) - 1


@pytest.mark.parametrize(("size", "spacing", "distance"), [(0.04, 0.3, 0.4), (0.04, 0.2, 0.3), (0.06, 0.3, 0.6)])
def test_small_tags_found_where_the_package_finds_none(size, spacing, distance):
    """16-20 px tags: the package's thresholding merges their 3-6 px gaps; the second pass at
    twice its scale finds them, and the scaled saddle window keeps their corners accurate."""
    from aprilgrid import Detector

    cam = load_camera(TUM_VI)
    grid = AprilGrid(6, 6, size, spacing)
    T = AF.board_views(grid, 3, distance)[1]
    img = AF.render_board(cam, T, grid)
    assert len(Detector("t36h11").detect(img)) == 0
    found = detect_grid_tags(img)
    assert len(found) >= 33
    cam_T = invert_T(T)
    err = np.concatenate(
        [
            np.linalg.norm(
                t.corners_uv - cam.project(grid.corners_board(t.tag_id) @ cam_T[:3, :3].T + cam_T[:3, 3]), axis=1
            )
            for t in found
        ]
    )
    assert np.percentile(err, 95) < 0.4 and err.max() < 0.6, (np.percentile(err, 95), err.max())


def test_our_decode_catches_a_wrong_corner_order(views):
    _, _, images = views
    t = detect_grid_tags(images[0])[0]
    assert code_check(images[0], t.corners_uv, t.tag_id)[0] == 0
    assert code_check(images[0], np.roll(t.corners_uv, 1, axis=0), t.tag_id)[0] > 6  # rotated by 90°
    assert code_check(images[0], t.corners_uv[::-1], t.tag_id)[0] > 6  # mirrored
    assert code_check(images[0], t.corners_uv, t.tag_id + 1)[0] > 6  # another id


def test_plain_detector_hint_on_an_aprilgrid_and_not_on_tags(views, tmp_path):
    _, _, images = views
    det = TagDetector(DetectorSettings())
    assert len(det.detect(images[0])) < 4 and det.last_grid_tags == len(GRID.ids)
    cam = F.small_camera(0.3)
    tags = F.tag_grid(list(range(9)), 0.08, 0.2, 3)
    plain = cv2.cvtColor(F.render(cam, F.look_at(np.array([0.1, -0.1, 0.9]), np.zeros(3)), tags), cv2.COLOR_BGR2GRAY)
    assert grid_tag_count(plain) == 0
    assert len(det.detect(plain)) >= 4 and det.last_grid_tags == 0


def test_vispose_detect_says_aprilgrid_in_one_line(views, tmp_path, capsys):
    from vispose.cli import main

    cam, poses, _ = views
    AF.write_frames(tmp_path / "frames", cam, GRID, poses[:2])
    assert main(["detect", str(tmp_path / "frames")]) == 0
    out = capsys.readouterr().out
    hint = [line for line in out.splitlines() if "Kalibr aprilgrid" in line and "--aprilgrid" in line]
    assert len(hint) == 3 and hint[-1].startswith("2 of 2 images look like a Kalibr aprilgrid")
    assert "--small-tag-budget" not in out
    grid_yaml = AF.write_grid_yaml(tmp_path / "aprilgrid.yaml", GRID)
    assert main(["detect", str(tmp_path / "frames"), "--aprilgrid", str(grid_yaml)]) == 0
    out = capsys.readouterr().out
    assert f"detections: {2 * len(GRID.ids)} in 2 images, {2 * len(GRID.ids)} usable" in out
    assert "Kalibr aprilgrid" not in out


def test_detection_cache_is_keyed_by_the_detector_mode(views, tmp_path):
    cam, poses, _ = views
    AF.write_frames(tmp_path / "frames", cam, GRID, poses[:1])
    paths = sorted((tmp_path / "frames").iterdir())
    cache = tmp_path / "detections.json"
    plain = detect_images(paths, DetectorSettings(), cache_path=cache, camera=cam)
    grid = detect_images(paths, DetectorSettings(aprilgrid=True), cache_path=cache, camera=cam)
    assert len(plain[0].detections) < 4 and plain[0].grid_tags == len(GRID.ids)
    assert aprilgrid_hint(plain) is not None and aprilgrid_hint(grid) is None
    assert len(grid[0].detections) == len(GRID.ids)
    again = detect_images(paths, DetectorSettings(), cache_path=cache, camera=cam)
    assert len(again[0].detections) == len(plain[0].detections) and again[0].grid_tags == len(GRID.ids)


def _poses(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        return {
            row["image"]: np.array([float(row[k]) for k in ("x", "y", "z", "qw", "qx", "qy", "qz")])
            for row in csv.DictReader(f)
        }


def test_tagslam_aprilgrid_poses_synthetic_fisheye_frames(views, tmp_path, capsys):
    from vispose.cli import main

    cam, poses, _ = views
    names = AF.write_frames(tmp_path / "frames", cam, GRID, poses)
    save_camera_kalibr(tmp_path / "cam.yaml", cam)
    grid_yaml = AF.write_grid_yaml(tmp_path / "aprilgrid.yaml", GRID)
    out = tmp_path / "out"
    argv = ["tagslam", "--images", str(tmp_path / "frames"), "--camera", str(tmp_path / "cam.yaml")]
    assert main([*argv, "--aprilgrid", str(grid_yaml), "-o", str(out)]) == 0
    assert "frames: 3, posed 3, flagged 0" in capsys.readouterr().out
    got = _poses(out / "camera_poses.csv")
    for name, T in zip(names, poses):
        est = pose7_to_T(got[name])
        assert np.linalg.norm(est[:3, 3] - T[:3, 3]) < 0.002
        assert math.degrees(float(rotation_angle(est[:3, :3], T[:3, :3]))) < 0.2
    with (out / "quality.csv").open() as f:
        assert all(float(row["rms_px"]) < 0.4 for row in csv.DictReader(f))
    # the same frames with a plain tags file: the error names --aprilgrid
    tags = tmp_path / "tags.yaml"
    tags.write_text(yaml.safe_dump({"default_tag_size": 0.06, "anchor": {"id": 10}}))
    assert main([*argv, "--tags", str(tags), "-o", str(tmp_path / "plain")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--aprilgrid" in err


# ------------------------------------------------------------------------------------------------
# real frames (skipped without the shared data)
# ------------------------------------------------------------------------------------------------

real = pytest.mark.skipif(not GRIDS.is_dir(), reason="no shared real aprilgrid frames")


@real
@pytest.mark.parametrize("name", ["top.png", "top_right.png", "two_boards.png"])
def test_real_frames_as_many_tags_as_the_aprilgrid_package(name):
    from aprilgrid import Detector

    gray = load_image(GRIDS / name, color=False)
    ref = {
        int(d.tag_id): np.asarray(d.corners, dtype=np.float64).reshape(4, 2) for d in Detector("t36h11").detect(gray)
    }
    ours = {t.tag_id: t for t in TagDetector(DetectorSettings(aprilgrid=True)).detect(gray)}
    assert len(ref) >= 27 and set(ref) <= set(ours)
    diff = np.concatenate([np.linalg.norm(ours[i].corners_uv - ref[i], axis=1) for i in ref])
    assert diff.max() < 0.5
    assert sum(t.hamming == 0 for t in ours.values()) >= len(ours) - 1
    plain = TagDetector(DetectorSettings())
    assert len(plain.detect(gray)) < 4 and plain.last_grid_tags >= 27


@real
def test_real_tum_vi_frames_posed_by_tagslam(tmp_path, capsys):
    from vispose.cli import main

    (tmp_path / "frames").mkdir()
    for name in ("top.png", "top_right.png"):
        (tmp_path / "frames" / name).write_bytes((GRIDS / name).read_bytes())
    save_camera_kalibr(tmp_path / "cam.yaml", load_camera(TUM_VI).scaled(2.0))  # 512 x 512 calibration, 1024 frames
    grid_yaml = _write(tmp_path, KALIBR_YAML)
    argv = ["tagslam", "--images", str(tmp_path / "frames"), "--camera", str(tmp_path / "cam.yaml")]
    assert main([*argv, "--aprilgrid", str(grid_yaml), "-o", str(tmp_path / "out")]) == 0
    assert "frames: 2, posed 2, flagged 0" in capsys.readouterr().out
    with (tmp_path / "out" / "quality.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert all(int(r["n_tags"]) >= 25 and float(r["rms_px"]) < 0.3 for r in rows)
    poses = _poses(tmp_path / "out" / "camera_poses.csv")
    assert all(0.5 < np.linalg.norm(p[:3]) < 1.5 for p in poses.values())  # the board 0.8-1 m away


@real
def test_no_aprilgrid_hint_on_apriltags_photos():
    photos = sorted((REALDATA / "apriltag_test").glob("*.jpg"))
    if not photos:
        pytest.skip("no AprilTag test photos")
    assert all(grid_tag_count(load_image(p, color=False)) == 0 for p in photos)
