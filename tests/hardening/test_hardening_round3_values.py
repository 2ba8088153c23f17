"""Hardening round 3 (issue 25, sections 3 and 4): values that crashed or hung a command, and
messages whose numbers did not follow from each other.

Where the issue names a command, it runs as a real subprocess: exit status 2, one line on
stderr, no traceback. The summary lines are parsed and their numbers checked against each other.
"""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hardening_fixtures import CAMERA, exported_scene, one_line_exit_2, run_cli, write_tiny_scene

from vispose.errors import VisposeError
from vispose.project.placing import MAX_CLICKS, Click, solve_from_clicks
from vispose.transforms import invert_T, make_T, rotvec_to_matrix, transform_points

TIMEOUT_S = 300


_run = run_cli
_one_line_exit_2 = one_line_exit_2


# ------------------------------------------------------------------------------ project place


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return write_tiny_scene(tmp_path_factory.mktemp("tiny"), frames=2, objects=1)


#: model points of a 5 cm box's corners and centre (not coplanar)
BOX = np.array([[0, 0, 0], [0.025, 0.025, 0.025], [-0.025, 0.025, -0.025], [0.025, -0.025, -0.025], [0.01, 0, 0.02]])
POSES = {"000000.png": make_T(np.eye(3), [0.0, 0.0, -1.0])}


def _seen(points: np.ndarray, world_T_obj: np.ndarray) -> np.ndarray:
    return np.asarray(CAMERA.project(transform_points(invert_T(POSES["000000.png"]) @ world_T_obj, points)))


def _clicks(uv: Any, points: Any) -> list[Click]:
    return [Click("000000.png", np.asarray(u, float), np.asarray(p, float)) for u, p in zip(uv, points, strict=True)]


def _write_clicks(path: Path, uv: Any, points: Any) -> Path:
    rows = ["image,u,v,x_obj,y_obj,z_obj"]
    for u, p in zip(uv, points, strict=True):
        rows.append(",".join(["000000.png", *(repr(float(v)) for v in (*u, *p))]))
    path.write_text("\n".join(rows) + "\n")
    return path


TRUTH = make_T(rotvec_to_matrix([0.3, -0.2, 0.1]), [0.01, 0.0, 0.0])
LINE = np.array([[k * 0.01, 0.0, 0.0] for k in range(5)])
PLANE = np.array([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0], [0.02, 0.03, 0]])

#: case -> (pixels, model points, what the one line says); None: the true projection
PLACE_CASES: dict[str, tuple[Any, Any, str]] = {
    "identical clicks": ([(30.0, 20.0)] * 5, [(0.0, 0.0, 0.0)] * 5, "are one point"),
    "identical model points": (None, [(0.01, 0.02, 0.0)] * 5, "are one point"),
    "collinear model points": (None, LINE, "lie on one line"),
    "pixel 1e308": ([(1e308, 20.0)] + [(30.0, 20.0)] * 4, BOX, "outside the 64x48 image"),
    "pixel off the image": ([(64.0, 20.0)] + [(30.0, 20.0)] * 4, BOX, "outside the 64x48 image"),
    "model point 1e200": (None, [(1e200, 0.0, 0.0), *BOX[1:]], "beyond 1e+07 m"),
}


def _case(name: str) -> tuple[np.ndarray, np.ndarray, str]:
    uv, pts, says = PLACE_CASES[name]
    pts = np.asarray(pts, float)
    if uv is None:
        uv = _seen(np.minimum(pts, 1.0), TRUTH)
    return np.asarray(uv, float), pts, says


@pytest.mark.parametrize("case", sorted(PLACE_CASES))
def test_place_refuses_clicks_that_fix_no_pose_in_one_line(tiny, tmp_path, case):
    """Identical, collinear and absurd clicks: one line, exit 2 (cv2.solvePnP asserted, least
    squares raised on infinities)."""
    uv, pts, says = _case(case)
    clicks = _write_clicks(tmp_path / "clicks.csv", uv, pts)
    r = _run("vispose", "project", "place", str(tiny.project_path), "--object", "1", "--points", str(clicks))
    _one_line_exit_2(r, says)


@pytest.mark.parametrize("case", ["identical clicks", "identical model points", "collinear model points"])
def test_solve_from_clicks_refuses_without_a_start(case):
    """The library call, with no starting pose (PnP is the only start): a VisposeError."""
    uv, pts, says = _case(case)
    with pytest.raises(VisposeError, match=says):
        solve_from_clicks(CAMERA, _clicks(uv, pts), POSES)


def test_coplanar_and_scaled_model_points_still_solve():
    """Coplanar model points fix a pose (planar PnP); points in millimetres or kilometres start
    PnP as well (it runs on points scaled to unit spread)."""
    fit = solve_from_clicks(CAMERA, _clicks(_seen(PLANE, TRUTH), PLANE), POSES)
    assert fit.rms_px < 0.05 and np.allclose(fit.world_T_obj, TRUTH, atol=1e-4)
    for scale in (1e-3, 1e3):
        T = make_T(TRUTH[:3, :3], [0.0, 0.0, scale - 1.0])  # the same view of a scaled object
        fit = solve_from_clicks(CAMERA, _clicks(_seen(BOX * scale, T), BOX * scale), POSES)
        assert fit.rms_px < 0.05, scale


def test_frames_whose_clicks_cannot_start_pnp_are_passed_over():
    """Four clicks at one pixel give no PnP start (SQPnP asserted on them); with a starting pose
    the solve still runs, and so does one with a good frame beside it."""
    poses = {**POSES, "000001.png": POSES["000000.png"]}
    same = [Click("000001.png", np.array([30.0, 20.0]), p) for p in BOX]
    good = _clicks(_seen(BOX, TRUTH), BOX)
    fit = solve_from_clicks(CAMERA, good + same, poses)
    assert np.isfinite(fit.rms_px)
    with pytest.raises(VisposeError, match="cannot start the solve"):
        solve_from_clicks(CAMERA, same, poses)
    assert np.isfinite(solve_from_clicks(CAMERA, same, poses, initial_world_T_obj=TRUTH).rms_px)


def test_place_caps_the_number_of_clicks(tiny, tmp_path):
    """200,000 clicks were solved for minutes until the process was killed: refused at once."""
    n = 200_000
    uv = np.tile(_seen(BOX, TRUTH), (n // len(BOX), 1))
    clicks = _write_clicks(tmp_path / "clicks.csv", uv, np.tile(BOX, (n // len(BOX), 1)))
    r = _run("vispose", "project", "place", str(tiny.project_path), "--object", "1", "--points", str(clicks))
    _one_line_exit_2(r, f"{n} clicks, more than {MAX_CLICKS}", str(clicks))
    with pytest.raises(VisposeError, match="more than"):
        solve_from_clicks(
            CAMERA, _clicks(uv[: MAX_CLICKS + 1], np.tile(BOX, (n // len(BOX), 1))[: MAX_CLICKS + 1]), POSES
        )


# ------------------------------------------------------------------------------ COCO values


@pytest.fixture(scope="module")
def coco(tmp_path_factory: pytest.TempPathFactory, headless_gl: None) -> dict[str, Any]:
    """A tiny scene's COCO export (image_root absolute, so edited copies find the frames)."""
    scene = exported_scene(tmp_path_factory.mktemp("coco"))
    return {"root": scene["root"], "data": scene["coco"], "project": scene["project"]}


def _write(path: Path, data: Any) -> Path:
    path.write_text(json.dumps(data))
    return path


BIG = 10**30  # a JSON integer, not the float 1e30 (refused as "expected an integer" already)

ID_CASES = {
    "annotations[0].id": lambda d: d["annotations"][0].__setitem__("id", BIG),
    "annotations[0].image_id": lambda d: d["annotations"][0].__setitem__("image_id", BIG),
    "images[0].id": lambda d: d["images"][0].__setitem__("id", -BIG),
    "images[0].frame_index": lambda d: d["images"][0].__setitem__("frame_index", BIG),
    "categories[0].id": lambda d: d["categories"][0].__setitem__("id", 2**53),
}


@pytest.mark.parametrize("key", sorted(ID_CASES))
@pytest.mark.parametrize("command", ["stats", "cull"])
def test_an_id_beyond_2_53_is_one_line(coco, tmp_path, key, command):
    """``id: 10**30`` crashed ``uwhandles stats`` (OverflowError into int64), and ``cull`` copied it on."""
    data = copy.deepcopy(coco["data"])
    ID_CASES[key](data)
    path = _write(tmp_path / "annotations.json", data)
    if command == "stats":
        r = _run("uwhandles", "stats", str(path), "--quiet")
    else:
        r = _run("vispose", "cull", str(path), "--frames", "0", "-o", str(tmp_path / "culled.json"), "--quiet")
    _one_line_exit_2(r, key, "within +-2**53", str(path))
    assert not (tmp_path / "culled.json").exists()


def test_a_prediction_id_beyond_2_53_is_one_line(coco, tmp_path):
    gt = _write(tmp_path / "gt.json", coco["data"])
    ann = coco["data"]["annotations"][0]
    pred = _write(tmp_path / "pred.json", [{"image_id": BIG, "category_id": ann["category_id"], "pose": ann["pose"]}])
    r = _run("uwhandles", "eval", "--gt", str(gt), "--pred", str(pred), "--quiet")
    _one_line_exit_2(r, "[0].image_id", "within +-2**53")


@pytest.mark.parametrize(
    "argv",
    [
        ["uwhandles", "merge", "{coco}", "-o", "{out}/merged.json"],
        ["vispose", "cull", "{coco}", "--frames", "0", "-o", "{out}/culled.json"],
        ["vispose", "contact-sheet", "{coco}", "-o", "{out}/sheet.png"],
        ["uwhandles", "crops", "{coco}", "-o", "{out}/crops", "--size", "16"],
    ],
    ids=lambda a: a[1],
)
def test_a_nul_in_image_root_is_one_line(coco, tmp_path, argv):
    """``image_root: "a\\0b"`` reached os.path.realpath (ValueError: embedded null byte)."""
    data = copy.deepcopy(coco["data"])
    data["info"]["image_root"] = "a\x00b"
    path = _write(tmp_path / "annotations.json", data)
    out = tmp_path / "out"
    out.mkdir()
    r = _run(*[a.format(coco=path, out=out) for a in argv], "--quiet")
    _one_line_exit_2(r, "info.image_root contains a NUL", str(path))
    assert not any(out.iterdir())


def test_a_nul_in_file_name_is_one_line(coco, tmp_path):
    data = copy.deepcopy(coco["data"])
    data["images"][0]["file_name"] = "a\x00b.png"
    path = _write(tmp_path / "annotations.json", data)
    r = _run("uwhandles", "merge", str(path), "-o", str(tmp_path / "merged.json"), "--quiet")
    _one_line_exit_2(r, "images[0].file_name", "NUL", str(path))


# ------------------------------------------------------------------------------ long output names


def test_hidden_names_of_a_long_output_stay_within_255_bytes(tmp_path):
    """Every atomic writer's temporary is ``.NAME.HOST.PID.XXXXXXXX.tmp``: past ~200 bytes of
    NAME it passed 255 (ENAMETOOLONG). Now any name the file system takes can be written, and
    its temporaries, lock and journal are still ours (named, swept) and distinct per name."""
    from vispose.export.staging import journal_path
    from vispose.io_utils import OutputLock, save_json
    from vispose.temp_files import make_temp_file, temporary_name

    names = ["é" * 127 + ".json", "x" * 250 + ".json", "x" * 249 + "y.json"]  # 259 bytes is refused below
    assert len(names[0].encode()) == 259
    for name in names[1:]:
        target = tmp_path / name
        fd, tmp = make_temp_file(target)
        os.close(fd)
        assert len(Path(tmp).name.encode()) <= 255 and temporary_name(tmp, target) is not None
        assert temporary_name(tmp, tmp_path / names[2 if name == names[1] else 1]) is None
        Path(tmp).unlink()
        lock = OutputLock(target).acquire()
        assert len(lock.path.name.encode()) <= 255
        lock.release()
        assert len(journal_path(target).name.encode()) <= 255
        save_json(target, {"ok": 1})
        assert json.loads(target.read_text()) == {"ok": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names[1:])
    with pytest.raises(VisposeError, match="259 bytes, longer than the 255"):
        save_json(tmp_path / names[0], {})


def test_export_to_a_230_character_name_and_refusal_past_255(coco, tmp_path):
    name = "a" * 225 + ".json"
    r = _run("vispose", "export", str(coco["project"]), "-o", str(tmp_path / name), "--quiet")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / name).read_text())["images"]
    too_long = "b" * 300 + ".json"
    r = _run("vispose", "export", str(coco["project"]), "-o", str(tmp_path / too_long), "--quiet")
    _one_line_exit_2(r, "305 bytes, longer than the 255 bytes its file system allows", "shorter name")
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


# ------------------------------------------------------------------------------ vispose detect


def _frames(folder: Path, names: list[str], image: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    import cv2

    pixels = cv2.imread(str(image))
    for n in names:
        assert cv2.imwrite(str(folder / n), pixels)
    return folder


def test_detect_draws_one_overlay_per_image(tiny, tmp_path):
    """``x.png`` and ``x.jpg`` were both drawn to ``x.png`` (one lost, exit 0); a 240-byte image
    name could not be drawn at all. Now each has its overlay and the count says so."""
    long = "L" * 240 + ".png"
    images = _frames(tmp_path / "imgs", ["x.png", "x.jpg", "y.png", long], tiny.root / "images" / "000000.png")
    (images / "z.png").write_bytes(b"not an image")
    ov = tmp_path / "ov"
    r = _run("vispose", "detect", str(images), "--overlay", str(ov))
    assert r.returncode == 0, r.stderr
    drawn = sorted(p.name for p in ov.iterdir() if not p.name.startswith("."))
    assert drawn == sorted(["x.png.png", "x.jpg.png", "y.png", long])
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("wrote") and "overlays" in ln)
    n, missing = (int(w) for w in line.replace("(", " ").split() if w.isdigit())
    assert (n, missing) == (len(drawn), 1) and n + missing == 5


def test_detect_of_one_unreadable_image_is_one_line(tmp_path):
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    _one_line_exit_2(_run("vispose", "detect", str(broken)), str(broken), "could not be read")
    folder = tmp_path / "all_broken"
    folder.mkdir()
    for n in ("a.png", "b.png"):
        (folder / n).write_bytes(b"garbage")
    _one_line_exit_2(_run("vispose", "detect", str(folder)), "none of the 2 images could be read")


def test_detect_refuses_a_calibration_of_another_size_as_tagslam_does(tiny, tmp_path):
    from vispose.camera.files import save_camera_kalibr

    other = tmp_path / "camchain_128x96.yaml"
    save_camera_kalibr(other, CAMERA.scaled(2.0))
    r = _run("vispose", "detect", str(tiny.root / "images"), "--camera", str(other))
    _one_line_exit_2(r, "images are 64x48 but the calibration is 128x96", str(tiny.root / "images"))
    r = _run("vispose", "detect", str(tiny.root / "images"), "--camera", str(tiny.root / "camchain.yaml"))
    assert r.returncode == 0, r.stderr


def test_detections_in_a_frame_of_another_size_are_counted_as_tagslam_skips_them():
    """A folder of mixed sizes: tag SLAM skips the frames of another size than the calibration;
    ``vispose detect`` said their tags were usable."""
    from vispose.tagslam.detect import FrameDetections, RawDetection, check_frames
    from vispose.tagslam.detect_report import detection_records, summary_lines
    from vispose.tagslam.filters import FilterSettings

    quad = np.array([[20.0, 30.0], [40.0, 30.0], [40.0, 10.0], [20.0, 10.0]])
    tag = RawDetection(3, 0, 80.0, quad)
    frames = [FrameDetections("a.png", (tag,), size=(64, 48)), FrameDetections("b.png", (tag,), size=(128, 96))]
    assert check_frames(frames, CAMERA, Path("f")) == [("b.png", "image is 128x96")]
    records = detection_records(
        frames, FilterSettings(min_tag_area_px=1.0, image_border_px=1.0), lambda t: True, CAMERA
    )
    assert [r.dropped_by for r in records] == [None, "image_size"]
    lines = summary_lines(records, frames)
    assert "detections: 2 in 2 images, 1 usable for tag SLAM" in lines
    assert "dropped: 1 in images of another size than the calibration (use this camera's calibration)" in lines


# ------------------------------------------------------------------------------ empty results


def test_stats_of_an_empty_file_is_one_line(coco, tmp_path):
    for what, edit, says in (
        ("no images", lambda d: d.update(images=[], annotations=[]), "holds no images"),
        ("no annotations", lambda d: d.update(annotations=[]), "holds 4 images but no annotation"),
    ):
        data = copy.deepcopy(coco["data"])
        edit(data)
        path = _write(tmp_path / f"{what}.json", data)
        _one_line_exit_2(_run("uwhandles", "stats", str(path)), str(path), says)


def test_a_cull_that_removes_every_frame_is_one_line(coco, tmp_path):
    path = _write(tmp_path / "annotations.json", coco["data"])
    out = tmp_path / "culled.json"
    r = _run("vispose", "cull", str(path), "--frames", "0-3", "-o", str(out))
    _one_line_exit_2(r, str(path), "would remove all 4 images")
    assert not out.exists()
    r = _run("vispose", "cull", str(path), "--frames", "0-2", "-o", str(out), "--allow-outside")  # frames elsewhere
    assert r.returncode == 0, r.stderr
    assert len(json.loads(out.read_text())["images"]) == 1


# ------------------------------------------------------------------------------ counts that add up


def _numbers(line: str) -> list[float]:
    import re

    return [float(x) for x in re.findall(r"\d+(?:\.\d+)?", line)]


def test_export_counts_each_left_out_frame_once(tmp_path, headless_gl):
    """Frames 0-2 excluded, frames 2 and 4 without a camera pose (2 is both): 4 left out of 6,
    where "3 excluded, 2 without a camera pose" read as 5."""
    from vispose.poses import load_pose_csv, save_pose_csv
    from vispose.project import load_project, save_project

    scene = write_tiny_scene(tmp_path / "scene", frames=6, objects=1)
    poses = load_pose_csv(scene.root / "camera_poses.csv")
    save_pose_csv(
        scene.root / "camera_poses.csv", {n: T for n, T in poses.items() if n not in ("000002.png", "000004.png")}
    )
    assert _run("vispose", "project", "rehash", str(scene.project_path)).returncode == 0
    project = load_project(scene.project_path, verify="skip")
    project.exclude_frames(["000000.png", "000001.png", "000002.png"])
    save_project(project, scene.project_path)
    r = _run("vispose", "export", str(scene.project_path), "-o", str(tmp_path / "out" / "a.json"), "--progress")
    assert r.returncode == 0, r.stderr
    exported = _numbers(next(ln for ln in r.stderr.splitlines() if ln.startswith("frames exported:")))
    left, excluded, poseless = _numbers(next(ln for ln in r.stderr.splitlines() if ln.startswith("frames left out:")))
    assert exported == [2] and (left, excluded, poseless) == (4, 3, 1)
    assert exported[0] + left == 6 and excluded + poseless == left
    assert len(json.loads((tmp_path / "out" / "a.json").read_text())["images"]) == exported[0]


def test_synth_rate_follows_from_the_time_beside_it(tiny, tmp_path, headless_gl):
    """ "30 frames in 2.1 s (21.1 frames/s)": the rate was over the frame loop, the time the
    whole run's. Now the line gives both times, and the rate is frames over the loop's."""
    out = tmp_path / "synth"
    r = _run(
        "uwhandles", "synth", str(out), "--preset", "tiny", "--frames", "2", "--seed", "1", "--scale", "1",
        "--camera", str(tiny.root / "camchain.yaml"), "--progress",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    line = next(ln for ln in r.stderr.splitlines() if "frames/s" in ln)
    n, total, n2, loop, rate = _numbers(line.split(": ", 1)[1])
    assert n == n2 == 2 and loop <= total + 0.05
    assert n / (loop + 0.005) - 0.05 <= rate <= n / max(loop - 0.005, 1e-3) + 0.05, line
