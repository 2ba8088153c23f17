"""Nothing hangs, nothing eats the machine (issue 15, section 6), and the flags and keys that are
silently accepted today are refused (section 5): FIFOs and ``/dev/zero`` as inputs, YAML alias
bombs, detector settings that crash pupil-apriltags, sizes checked before anything is allocated,
each error one line naming the flag or key."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hardening_fixtures import CAMERA, write_tiny_scene
from paths import ROOT

from uwhandles.cli import main as uwh_main
from vispose.camera.files import load_camera, save_camera_kalibr
from vispose.cli import main as vp_main
from vispose.errors import VisposeError

BOMB = "a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
    f"{c}: &{c} [{', '.join(['*' + p] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi")
)


def _run_with_timeout(code: str, timeout: float = 20.0) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env)


@pytest.mark.parametrize("kind", ["fifo", "dev-zero"])
@pytest.mark.parametrize("reader", ["calibration", "tag_map"])
def test_special_files_are_refused_without_reading(tmp_path, kind, reader):
    """A FIFO would block forever, /dev/zero never ends: both are refused in one line (run in a
    child with a timeout, so a regression fails instead of hanging the suite)."""
    if kind == "fifo":
        target = tmp_path / "input.yaml"
        os.mkfifo(target)
    else:
        if not Path("/dev/zero").exists():
            pytest.skip("no /dev/zero")
        target = Path("/dev/zero")
    if reader == "calibration":
        call = f"from vispose.camera.files import load_camera; load_camera({str(target)!r})"
    else:
        tags = tmp_path / "tags.yaml"
        tags.write_text(f"default_tag_size: 0.05\nanchor: {{id: 0}}\ntag_map: {str(target)!r}\n")
        call = f"from vispose.tagslam.config import load_tags_config; load_tags_config({str(tags)!r})"
    code = f"from vispose.errors import VisposeError\ntry:\n    {call}\nexcept VisposeError as e:\n    print(e)\n"
    proc = _run_with_timeout(code)
    assert proc.returncode == 0, proc.stderr
    assert "found a FIFO" in proc.stdout or "found a device" in proc.stdout, proc.stdout


def test_size_limit_per_kind_of_file(tmp_path):
    from vispose.io_utils import READ_LIMITS, read_text

    p = tmp_path / "camchain.yaml"
    with p.open("wb") as f:
        f.truncate(READ_LIMITS["calibration file"] + 1)  # sparse: costs no disk
    with pytest.raises(VisposeError, match="calibration file is 16 MB, more than the limit of 16 MB"):
        read_text(p, "calibration file")


@pytest.mark.parametrize("reader", ["calibration", "tags", "models", "training config"])
def test_yaml_alias_bomb_is_refused_at_once(tmp_path, reader):
    p = tmp_path / "bomb.yaml"
    text = {"calibration": "cam0:\n  x: 1\n", "tags": "default_tag_size: 0.05\n"}.get(reader, "") + BOMB
    p.write_text(text)
    from uwhandles.train.config import load_config
    from vispose.models import load_registry
    from vispose.tagslam.config import load_tags_config

    load = {
        "calibration": load_camera,
        "tags": load_tags_config,
        "models": load_registry,
        "training config": load_config,
    }
    t0 = time.perf_counter()
    with pytest.raises(VisposeError, match="YAML aliases are not accepted"):
        load[reader](p)
    assert time.perf_counter() - t0 < 1.0


# -- calibration values accepted silently before ---------------------------------------------------


def _kalibr(tmp_path: Path, **changes: object) -> Path:
    import yaml

    p = tmp_path / "camchain.yaml"
    save_camera_kalibr(p, CAMERA)
    doc = yaml.safe_load(p.read_text())
    doc["cam0"].update(changes)
    p.write_text(yaml.safe_dump(doc))
    return p


@pytest.mark.parametrize(
    ("changes", "pattern"),
    [
        ({"resolution": [True, True]}, "boolean|true/false"),
        ({"resolution": [100000, 100000]}, "100000x100000 is more than 144 megapixels"),
        ({"intrinsics": [True, 20.0, 31.5, 23.5]}, "boolean|true/false"),
        ({"intrinsics": [1e308, 20.0, 31.5, 23.5]}, "beyond 1e\\+06 px"),
    ],
)
def test_calibration_values_are_refused(tmp_path, changes, pattern):
    p = _kalibr(tmp_path, **changes)
    with pytest.raises(VisposeError, match=pattern) as info:
        load_camera(p)
    assert str(p) in str(info.value)


def test_opencv_width_must_be_whole(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text(
        '%YAML:1.0\n---\nCamera.type: "KannalaBrandt8"\nCamera1.fx: 20.0\nCamera1.fy: 20.0\n'
        "Camera1.cx: 31.5\nCamera1.cy: 23.5\nCamera1.k1: 0.0\nCamera1.k2: 0.0\nCamera1.k3: 0.0\n"
        "Camera1.k4: 0.0\nCamera.width: 64.5\nCamera.height: 48\n"
    )
    with pytest.raises(VisposeError, match=r"Camera.width: expected a whole positive number of pixels, got 64.5"):
        load_camera(p)


def test_opencv_duplicated_keys_are_refused(tmp_path):
    p = tmp_path / "cam.yaml"
    p.write_text(
        '%YAML:1.0\n---\nCamera.type: "PinHole"\nCamera.fx: 20.0\nCamera.fy: 20.0\nCamera.cx: 31.5\n'
        "Camera.cy: 23.5\nCamera.k1: 0.0\nCamera.k2: 0.0\nCamera.p1: 0.0\nCamera.p2: 0.0\nCamera.fx: 40.0\n"
        "Camera.width: 64\nCamera.height: 48\n"
    )
    with pytest.raises(VisposeError, match=r"duplicate key 'Camera.fx' \(first given on line 4\)") as info:
        load_camera(p)
    assert ":12:" in str(info.value)


# -- flags: NaN, infinity, negative and huge values, each error naming the flag -----------------------


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory, headless_gl: None) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("scene")
    tiny = write_tiny_scene(root)
    out = root / "out" / "annotations.json"
    assert vp_main(["export", str(tiny.project_path), "-o", str(out), "--quiet"]) == 0
    (root / "tags.yaml").write_text("default_tag_size: 0.05\nanchor: {id: 0}\n")
    return {"root": root, "coco": out, "project": tiny.project_path}


def _flag_cases(s: dict[str, Path]) -> dict[str, tuple[object, list[str], str]]:
    r, coco, cam = s["root"], str(s["coco"]), str(s["root"] / "camchain.yaml")
    tagslam = ["tagslam", "--images", str(r / "images"), "--camera", cam, "--tags", str(r / "tags.yaml")]
    tagslam += ["-o", str(r / "slam")]
    frame = str(r / "images" / "000000.png")
    return {
        "tagslam --pixel-noise inf": (vp_main, [*tagslam, "--pixel-noise", "inf"], "--pixel-noise"),
        "tagslam --min-tag-area nan": (vp_main, [*tagslam, "--min-tag-area", "nan"], "--min-tag-area"),
        "tagslam --min-tag-area -5": (vp_main, [*tagslam, "--min-tag-area", "-5"], "--min-tag-area"),
        "tagslam --max-off-axis nan": (vp_main, [*tagslam, "--max-off-axis", "nan"], "--max-off-axis"),
        "tagslam --max-off-axis -1": (vp_main, [*tagslam, "--max-off-axis", "-1"], "--max-off-axis"),
        "tagslam --decimate 256": (vp_main, [*tagslam, "--decimate", "256"], "--decimate"),
        "tagslam --max-hamming 9": (vp_main, [*tagslam, "--max-hamming", "9"], "--max-hamming"),
        "cull --max-rms nan": (
            vp_main,
            ["cull", coco, "--from-quality", "q.csv", "--max-rms", "nan", "-o", "x"],
            "--max-rms",
        ),
        "cull --max-rms -1": (
            vp_main,
            ["cull", coco, "--from-quality", "q.csv", "--max-rms", "-1", "-o", "x"],
            "--max-rms",
        ),
        "perspective --size": (
            vp_main,
            ["perspective", frame, "--camera", cam, "--pixel", "3,3", "--size", "100000", "-o", "x.png"],
            "--size",
        ),
        "crops --size": (uwh_main, ["crops", coco, "-o", str(r / "crops"), "--size", "1000000"], "--size"),
        "contact-sheet --tile-width": (
            vp_main,
            ["contact-sheet", coco, "-o", "s.png", "--tile-width", "100000"],
            "--tile-width",
        ),
    }


CASE_NAMES = [
    "tagslam --pixel-noise inf",
    "tagslam --min-tag-area nan",
    "tagslam --min-tag-area -5",
    "tagslam --max-off-axis nan",
    "tagslam --max-off-axis -1",
    "tagslam --decimate 256",
    "tagslam --max-hamming 9",
    "cull --max-rms nan",
    "cull --max-rms -1",
    "perspective --size",
    "crops --size",
    "contact-sheet --tile-width",
]


@pytest.mark.parametrize("case", CASE_NAMES)
def test_flag_out_of_range_is_refused(scene, capsys, case):
    """Refused by the parser (exit 2 with the usage) or by the command (one line, exit 2)."""
    main, argv, flag = _flag_cases(scene)[case]
    try:
        rc = main([*argv, "--quiet"])  # type: ignore[operator]
    except SystemExit as exc:
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert flag in err and "error" in err, err


def test_cull_frame_range_beyond_any_video_is_refused_at_once(scene, capsys, tmp_path):
    t0 = time.perf_counter()
    rc = vp_main(["cull", str(scene["coco"]), "--frames", "0-999999999999", "-o", str(tmp_path / "c.json")])
    assert rc == 2 and time.perf_counter() - t0 < 5
    err = capsys.readouterr().err.strip()
    assert "--frames" in err and "beyond" in err and len(err.splitlines()) == 1


def test_contact_sheet_too_large_is_refused_before_drawing(scene, capsys, tmp_path):
    """4096-px tiles of a camera 64 x 48000 (allowed each) make a sheet over the limit."""
    import json

    coco = json.loads(scene["coco"].read_text())
    for cam in coco["cameras"]:
        cam["height"] = 48000
        cam["cy"] = 24000.0
    for im in coco["images"]:
        im["height"] = 48000
    for ann in coco["annotations"]:
        ann.pop("segmentation", None)
    p = tmp_path / "tall.json"
    p.write_text(json.dumps(coco))
    argv = ["contact-sheet", str(p), "--images", str(scene["root"] / "images"), "-o", str(tmp_path / "s.png")]
    rc = vp_main([*argv, "--tile-width", "4096", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--tile-width" in err and "megapixels" in err, err


# -- the detector -----------------------------------------------------------------------------------


def test_detector_settings_are_bounded():
    from vispose.tagslam.detect import DetectorSettings

    for bad in ({"decimate": 300.0}, {"decimate": float("nan")}, {"blur_sigma": -1.0}, {"max_hamming": 7}):
        with pytest.raises(VisposeError, match="detector setting"):
            DetectorSettings(**bad)  # type: ignore[arg-type]


def test_decimation_below_a_few_pixels_is_an_error_not_a_segfault(tmp_path):
    """``Detector(quad_decimate=32).detect`` of a 64 x 48 image segfaults inside pupil-apriltags;
    the frame is refused before (in a child, so a regression fails instead of killing pytest)."""
    import cv2
    import numpy as np

    cv2.imwrite(str(tmp_path / "000000.png"), np.zeros((48, 64), np.uint8))
    code = (
        "from vispose.tagslam.detect import DetectorSettings, _init_worker, _detect_file\n"
        "from vispose.errors import VisposeError\n"
        "_init_worker(DetectorSettings(decimate=32.0, small_tags=False))\n"
        f"try:\n    _detect_file({str(tmp_path / '000000.png')!r})\nexcept VisposeError as e:\n    print(e)\n"
    )
    proc = _run_with_timeout(code)
    assert proc.returncode == 0, proc.stderr
    assert "decimated by 32 is under 8 px" in proc.stdout and "--decimate" in proc.stdout


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("model", "width", 10**9),
        ("perspective", "size", 100000),
        ("silhouettes", "random", 10**8),
        ("references", "views", 10**6),
    ],
)
def test_training_sizes_are_bounded_by_key(tmp_path, section, key, value):
    from uwhandles.train.config import load_config

    p = tmp_path / "train.yaml"
    p.write_text(f"{section}:\n  {key}: {value}\n")
    with pytest.raises(
        VisposeError,
        match=rf"{section}\.{key}: expected an integer .*<= \d+, got {value} \(larger would not fit in memory\)",
    ) as info:
        load_config(p)
    assert str(p) in str(info.value)
