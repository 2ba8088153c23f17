"""Hardening round 3 (issue 25, sections 3 and 4): values that crashed or hung a command, and
messages whose numbers did not follow from each other.

Where the issue names a command, it runs as a real subprocess: exit status 2, one line on
stderr, no traceback. The summary lines are parsed and their numbers checked against each other.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hardening_fixtures import CAMERA, write_tiny_scene

from vispose.errors import VisposeError
from vispose.project.placing import MAX_CLICKS, Click, solve_from_clicks
from vispose.transforms import invert_T, make_T, rotvec_to_matrix, transform_points

TIMEOUT_S = 300


def _run(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``python -m vispose ...`` or ``python -m uwhandles ...`` (argv[0] names the package)."""
    return subprocess.run(
        [sys.executable, "-m", *argv], capture_output=True, text=True, timeout=TIMEOUT_S, cwd=cwd, check=False
    )


def _one_line_exit_2(r: subprocess.CompletedProcess[str], *patterns: str) -> str:
    err = r.stderr.strip()
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], err)
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "internal error" not in err, err
    for p in patterns:
        assert p in err, err
    return err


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
    from vispose.cli import main as vp_main

    root = tmp_path_factory.mktemp("coco")
    scene = write_tiny_scene(root)
    out = root / "out" / "annotations.json"
    assert vp_main(["export", str(scene.project_path), "-o", str(out), "--quiet"]) == 0
    data = json.loads(out.read_text())
    data["info"]["image_root"] = str(root / "images")
    for cat in data["categories"]:
        cat["model_file"] = str(root / "box.ply")
    return {"root": root, "data": data, "project": scene.project_path}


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
