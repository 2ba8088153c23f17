"""Tag SLAM end to end on ray-cast fisheye sequences with exact ground truth (tests/tagslam_fixtures.py).

Scenes (the UWHandles lens scaled to 0.3, 734x614):

* ``several``: 9 tags of 0.1016 m on the floor, 24 frames orbiting 0.75 m above; every frame sees
  all tags;
* ``close``: 6 small tags (0.0508 m) in a line 0.35 m apart, 40 frames sweeping 0.3 m above them
  (pixel noise 0.5 grey levels); most frames see one or two tags, the rest three.
"""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import replace

import cv2
import numpy as np
import pytest
import tagslam_fixtures as F
import yaml

from vispose.errors import VisposeError
from vispose.poses import load_pose_csv
from vispose.tagslam.api import TagSlamOptions, run_tagslam
from vispose.tagslam.detect import CACHE_NAME
from vispose.tagslam.detector import DetectorSettings
from vispose.tagslam.geometry import normalized_image_points
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.transforms import invert_T, make_T, rotation_angle

# the filters these scenes were designed with (the defaults scale the minimum tag area with the
# image and keep more of the small tags)
OPTIONS = TagSlamOptions(detector=DetectorSettings(decimate=1.0), min_tag_area_px=300.0, max_hamming=0)


def _make(root, which):
    cam = F.small_camera(0.3)
    if which == "several":
        tags = F.tag_grid(list(range(9)), 0.1016, 0.3, 3, seed=1)
        poses = F.orbit(24, 0.35, 0.75, 0.1, seed=1)
        gt = F.write_sequence(root, cam, poses, tags, 0, 0.1016, ss=3)
    else:
        tags = F.line_of_tags([0, 1, 2, 3, 4, 5], 0.0508, 0.35, seed=2)
        poses = F.low_sweep(40, -0.05, 1.8, 0.3, seed=2, ahead=0.05)
        gt = F.write_sequence(root, cam, poses, tags, 0, 0.0508, ss=2, noise=0.5)
    res = run_tagslam(root / "images", cam, root / "tags.yaml", root / "out", OPTIONS)
    return cam, gt, res


@pytest.fixture(scope="module")
def several(tmp_path_factory):
    root = tmp_path_factory.mktemp("several")
    return (root, *_make(root, "several"))


@pytest.fixture(scope="module")
def close(tmp_path_factory):
    root = tmp_path_factory.mktemp("close")
    return (root, *_make(root, "close"))


def _errors(gt, world_T_cam):
    pos, rot = [], []
    for name, T_true in zip(gt["names"], gt["world_T_cam"]):
        T = world_T_cam.get(name)
        if T is None:
            pos.append(np.nan)
            rot.append(np.nan)
        else:
            pos.append(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))
            rot.append(np.degrees(rotation_angle(T[:3, :3], T_true[:3, :3])))
    return np.array(pos), np.array(rot)


def _rerun_with(root, name, edit):
    """Re-solve from a copy of the detection cache changed by ``edit`` (no new detection)."""
    from vispose.cli.cmd_tagslam import RUN_FOLDER
    from vispose.output_marker import mark_output

    out = root / name
    out.mkdir(exist_ok=True)
    mark_output(out, RUN_FOLDER.name)  # a folder of an earlier run: ours, with its cache edited
    cache = json.loads((root / "out" / CACHE_NAME).read_text())
    edit(cache)
    (out / CACHE_NAME).write_text(json.dumps(cache))
    return out


def _corrupt(fraction, seed):
    def edit(cache):
        rng = np.random.default_rng(seed)
        for entry in cache["images"].values():
            for tag in entry["tags"]:
                if rng.random() < fraction:
                    k, a = rng.integers(4), rng.uniform(0, 2 * np.pi)
                    tag[3][2 * k] += 15 * np.cos(a)
                    tag[3][2 * k + 1] += 15 * np.sin(a)

    return edit


def test_several_tag_scene_accuracy(several):
    _, _, gt, res = several
    pos, rot = _errors(gt, res.world_T_cam)
    assert not np.any(np.isnan(pos))
    assert np.median(pos) <= 1.5e-3 and np.median(rot) <= 0.1
    tag_err = [np.linalg.norm(T[:3, 3] - gt["tags"][t].world_T_tag[:3, 3]) for t, T in res.world_T_tag.items()]
    assert len(tag_err) == 9 and max(tag_err) <= 1e-3
    assert not any(q.flag for q in res.quality)
    assert all(q.n_tags == 9 and not q.single_tag and not q.ambiguous for q in res.quality)


def test_output_files(several):
    root, _, gt, res = several
    out = root / "out"
    poses = load_pose_csv(out / "camera_poses.csv")
    assert list(poses) == gt["names"]
    for name, T in poses.items():
        np.testing.assert_allclose(T, res.world_T_cam[name], atol=1e-8)
    rows = list(csv.DictReader((out / "quality.csv").open()))
    assert list(rows[0]) == [
        "image",
        "n_tags",
        "rms_px",
        "max_px",
        "single_tag",
        "ambiguous",
        "interpolated",
        "position_sigma_m",
        "rotation_sigma_deg",
        "flag",
    ]
    assert len(rows) == 24 and all(0 < float(r["position_sigma_m"]) < 0.01 for r in rows)
    doc = yaml.safe_load((out / "poses.yaml").read_text())
    tags = doc["bodies"][0]["tag_map"]["tags"]
    assert sorted(t["id"] for t in tags) == list(range(9))
    # as TagSLAM writes them: no header line, every line its columns (TagSLAM's make_squash.py
    # reads each line as numbers and breaks on a '#' header)
    corners = (out / "tag_corners.txt").read_text().splitlines()
    assert len(corners) == 4 * len(res.observations)
    for line in corners:
        ts, tag, cam, corner, u, v = line.split()
        int(ts), int(tag), int(cam), int(corner), float(u), float(v)
    errors = (out / "error_map.txt").read_text().splitlines()
    for line in errors:
        err, ts, _factor = line.split()
        float(err), int(ts)
    assert any("proj:cam0-tag:3" in line for line in errors) and any("app:tag:0" in line for line in errors)
    assert "posed 24" in res.summary()


def _pnp_true_map(cam, gt, res):
    """Independent per-frame PnP given the true tag map (IPPE for one tag, SQPnP for more, then LM)."""
    obs = res.observations
    out = {}
    for f, name in enumerate(gt["names"]):
        idx = np.flatnonzero(obs.frame == f)
        if idx.size == 0:
            continue
        pts = np.concatenate(
            [
                tag_corners_tag(obs.size[i]) @ gt["tags"][int(obs.tag[i])].world_T_tag[:3, :3].T
                + gt["tags"][int(obs.tag[i])].world_T_tag[:3, 3]
                for i in idx
            ]
        )
        xy, _ = normalized_image_points(cam, obs.corners_uv[idx].reshape(-1, 2))
        if idx.size == 1:
            W = gt["tags"][int(obs.tag[idx[0]])].world_T_tag
            _, rv, tv = cv2.solvePnP(
                tag_corners_tag(obs.size[idx[0]]), xy, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE_SQUARE
            )
            cam_T_tag = make_T(cv2.Rodrigues(rv)[0], tv.ravel())
            out[name] = W @ invert_T(cam_T_tag)
        else:
            _ok, rv, tv = cv2.solvePnP(pts, xy, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
            rv, tv = cv2.solvePnPRefineLM(pts, xy, np.eye(3), None, rv, tv)
            out[name] = invert_T(make_T(cv2.Rodrigues(rv)[0], tv.ravel()))
    return out


def test_close_scene_no_flip_and_beats_per_frame_pnp(close):
    _, cam, gt, res = close
    counts = np.bincount(np.bincount(res.observations.frame))  # tags detected per frame
    assert counts[1] + counts[2] > 0.5 * len(res.quality)  # one or two tags in most frames (23 of 40)
    pos, _ = _errors(gt, res.world_T_cam)
    assert not np.any(np.isnan(pos))
    assert np.max(pos) <= 0.05 and np.median(pos) <= 4e-3
    pnp_pos, _ = _errors(gt, _pnp_true_map(cam, gt, res))
    assert np.nanmax(pos) < np.nanmax(pnp_pos)


@pytest.mark.parametrize("scene", ["several", "close"])
def test_corrupted_detections(scene, request):
    root, cam, gt, res = request.getfixturevalue(scene)
    clean, _ = _errors(gt, res.world_T_cam)
    out = _rerun_with(root, "corrupt", _corrupt(0.05, seed=7))
    bad = run_tagslam(root / "images", cam, root / "tags.yaml", out, OPTIONS)
    pos, _ = _errors(gt, bad.world_T_cam)
    assert np.nanmedian(pos) <= 1.3 * np.median(clean)
    flagged = {q.image for q in bad.quality if q.flag}
    for name, e in zip(gt["names"], pos):
        if not e <= 0.05:  # over 5 cm, or no pose at all
            assert name in flagged


def test_interpolate_and_unreadable_images(close, tmp_path):
    root, cam, gt, _res = close
    images = tmp_path / "images"
    shutil.copytree(root / "images", images)
    cv2.imwrite(str(images / "000010.png"), np.full((cam.height, cam.width, 3), 150, np.uint8))  # no tags
    (images / "000020.png").write_bytes(b"broken")
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(root / "out" / CACHE_NAME, out / CACHE_NAME)
    r = run_tagslam(images, cam, root / "tags.yaml", out, replace(OPTIONS, interpolate=True))
    assert [n for n, _ in r.unreadable] == ["000020.png"]
    q = {x.image: x for x in r.quality}
    assert q["000010.png"].interpolated and "interpolated" in q["000010.png"].flag
    assert q["000020.png"].interpolated
    i = gt["names"].index("000010.png")
    assert np.linalg.norm(r.world_T_cam["000010.png"][:3, 3] - gt["world_T_cam"][i][:3, 3]) < 0.03
    plain = run_tagslam(images, cam, root / "tags.yaml", out, OPTIONS)
    assert "000010.png" in plain.unposed and "no_tags" in {x.image: x for x in plain.quality}["000010.png"].flag


def test_bad_inputs(several, tmp_path):
    root, cam, gt, _res = several
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(VisposeError, match="no images"):
        run_tagslam(empty, cam, root / "tags.yaml", None, OPTIONS)
    cfg = yaml.safe_load((root / "tags.yaml").read_text())
    cfg["anchor"]["id"] = 99
    (tmp_path / "tags99.yaml").write_text(yaml.safe_dump(cfg))
    out = tmp_path / "o99"
    out.mkdir()
    shutil.copy(root / "out" / CACHE_NAME, out / CACHE_NAME)
    with pytest.raises(VisposeError, match="anchor tag 99 is never seen") as exc:
        run_tagslam(root / "images", cam, tmp_path / "tags99.yaml", out, OPTIONS)
    assert "tags seen: 0, 1, 2" in str(exc.value)
    two = tmp_path / "two"
    two.mkdir()
    for name in gt["names"][:2]:
        shutil.copy(root / "images" / name, two / name)
    with pytest.raises(VisposeError, match="calibration"):
        run_tagslam(two, cam.scaled(0.5), root / "tags.yaml", None, OPTIONS)


def test_unknown_tags_ignored_or_default_size(several, tmp_path):
    root, cam, _gt, res = several
    cfg = yaml.safe_load((root / "tags.yaml").read_text())
    cfg["unknown_tags"] = "ignore"
    cfg["tag_sizes"] = {0: 0.1016, 4: 0.1016, 5: 0.1016}
    (tmp_path / "ign.yaml").write_text(yaml.safe_dump(cfg))
    out = _rerun_with(root, "ign", lambda c: None)
    r = run_tagslam(root / "images", cam, tmp_path / "ign.yaml", out, OPTIONS)
    assert sorted(r.world_T_tag) == [0, 4, 5] and r.filters.ignored_id > 0
    assert sorted(res.world_T_tag) == list(range(9))  # the default_size run mapped all of them


def test_saved_tag_map_as_known_tags(several):
    root, cam, gt, _res = several
    out = _rerun_with(root, "again", lambda c: None)
    r = run_tagslam(root / "images", cam, root / "out" / "poses.yaml", out, OPTIONS)
    pos, _ = _errors(gt, r.world_T_cam)
    assert np.median(pos) <= 1.5e-3 and sorted(r.world_T_tag) == list(range(9))


def test_cli(several, tmp_path, capsys):
    from vispose.camera.files import save_camera_kalibr
    from vispose.cli import main

    root, cam, _gt, res = several
    save_camera_kalibr(tmp_path / "camchain.yaml", cam)
    out = _rerun_with(root, "cli", lambda c: None)
    argv = ["tagslam", "--images", str(root / "images"), "--camera", str(tmp_path / "camchain.yaml")]
    argv += ["--tags", str(root / "tags.yaml"), "-o", str(out), "--decimate", "1", "--min-tag-area", "300"]
    argv += ["--max-hamming", "0"]
    assert main(argv) == 0
    assert "posed 24" in capsys.readouterr().out
    assert load_pose_csv(out / "camera_poses.csv").keys() == res.world_T_cam.keys()
    assert (
        main(
            [
                "tagslam",
                "--images",
                str(root / "images"),
                "--camera",
                str(tmp_path / "camchain.yaml"),
                "--tags",
                str(tmp_path / "missing.yaml"),
                "-o",
                str(out),
            ]
        )
        == 2
    )
