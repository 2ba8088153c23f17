"""The field of view a calibration gives (vispose.camera.fov, ``vispose camera-info``; issue 25 §4):
bounded by what the lens images by the calibration, not by the frame's black corners, and the
same for the same lens whatever file it is read from."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from paths import REALDATA

from vispose.camera import EUCM, DoubleSphere, KannalaBrandt
from vispose.camera.fov import MAX_SENSITIVITY_DEG, field_of_view

#: RealSense T265 fisheye 1: OpenVINS' calibration (rs_t265.yaml cam0) and the one of TagSLAM's
#: test_21 (cameras.yaml cam0), both 848 x 800: two calibrations of one lens
T265_OPENVINS = (282.019963259348, 280.7145153126385, 415.9558137753508, 396.6613771975339)
T265_OPENVINS_K = (-0.003269003229949738, 0.05405258144204682, -0.05159409563898941, 0.010749180190267004)
T265_TAGSLAM = (286.712, 286.784, 420.914, 396.892)
T265_TAGSLAM_K = (-0.006671324837952852, 0.03932977095246315, -0.03556782007217407, 0.005536118987947702)


def _t265(intrinsics: tuple[float, ...], k: tuple[float, ...]) -> KannalaBrandt:
    return KannalaBrandt.create(848, 800, *intrinsics, k=k)


def _camera_info(path: Path, *extra: str) -> dict[str, Any]:
    r = subprocess.run(
        [sys.executable, "-m", "vispose", "camera-info", str(path), "--json", *extra],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert r.returncode == 0, r.stderr
    return dict(json.loads(r.stdout))


def test_two_calibrations_of_one_t265_give_about_one_field_of_view():
    """The frame's corners are black: through them the old figure read 182.4 deg horizontal from
    one calibration and 227.7 deg from the other. Both now end where the calibration stops imaging
    (a circle of about 400 px), and the flat one says so."""
    a, b = (field_of_view(_t265(*c)) for c in ((T265_OPENVINS, T265_OPENVINS_K), (T265_TAGSLAM, T265_TAGSLAM_K)))
    for fov in (a, b):
        assert 160 < fov.horizontal < 175 and 160 < fov.vertical < 175 and 160 < fov.diagonal < 175
        assert fov.off_axis["corners"] < 90 and "top-left" in fov.beyond
    assert abs(a.horizontal - b.horizontal) < 5 and abs(a.diagonal - b.diagonal) < 5
    assert a.bound == "turn" and not a.warnings and a.notes
    assert b.bound == "flat" and len(b.warnings) == 1 and "flattens past 85.8 deg" in b.warnings[0]


def test_an_equidistant_lens_reads_its_angles_exactly():
    """k = 0: r = f theta, so an edge r px from the centre is r / f radians off axis, no note."""
    cam = KannalaBrandt.create(640, 480, 200.0, 200.0, 319.5, 239.5, k=(0, 0, 0, 0))
    fov = field_of_view(cam)
    assert fov.off_axis["left"] == pytest.approx(math.degrees(320 / 200), abs=0.01)
    assert fov.off_axis["top"] == pytest.approx(math.degrees(240 / 200), abs=0.01)
    assert fov.off_axis["corners"] == pytest.approx(math.degrees(400 / 200), abs=0.01)
    assert fov.horizontal == pytest.approx(2 * math.degrees(1.6), abs=0.02)
    assert not fov.beyond and not fov.notes and not fov.warnings
    assert fov.fov_deg(cam)["max"] == pytest.approx(2 * math.degrees(cam.max_angle))


def test_a_figure_past_max_angle_is_bounded_by_it():
    cam = KannalaBrandt.create(640, 480, 100.0, 100.0, 319.5, 239.5, k=(0, 0, 0, 0), max_angle=math.radians(150))
    fov = field_of_view(cam)
    assert fov.off_axis["corners"] == pytest.approx(150.0, abs=0.05) and fov.bound == "max_angle"
    assert fov.beyond == ("left", "right", "top-left", "top-right", "bottom-left", "bottom-right")
    assert fov.horizontal == pytest.approx(300.0, abs=0.1) and "150.0 deg" in fov.notes[0]
    assert fov.off_axis["top"] == pytest.approx(math.degrees(2.4), abs=0.01)  # 240 px: inside


def test_the_sensitivity_bound_is_what_it_says():
    """Where the figure stops for flatness, a 1 % error in the radius moves the angle by
    :data:`MAX_SENSITIVITY_DEG`: r / (dr/dtheta) / 100 is that many degrees there, less just inside."""
    cam = _t265(T265_TAGSLAM, T265_TAGSLAM_K)
    fov = field_of_view(cam)

    def sensitivity_deg(deg: float) -> float:
        t = np.radians([deg - 0.01, deg, deg + 0.01])
        r = cam.project(np.stack([np.sin(t), 0 * t, np.cos(t)], axis=1))[:, 0] - cam.cx
        return math.degrees(0.01 * r[1] / ((r[2] - r[0]) / (t[2] - t[0])))

    assert sensitivity_deg(fov.imaged_deg) == pytest.approx(MAX_SENSITIVITY_DEG, abs=0.05)
    assert sensitivity_deg(fov.imaged_deg - 1.0) < MAX_SENSITIVITY_DEG < sensitivity_deg(fov.imaged_deg + 1.0)


def _formats(root: Path) -> dict[str, tuple[Path, tuple[str, ...]]]:
    """The OpenVINS T265 fisheye 1 written in every calibration format that holds Kannala-Brandt."""
    fx, fy, cx, cy = T265_OPENVINS
    k = T265_OPENVINS_K
    kalibr = (
        "cam0:\n  camera_model: pinhole\n  distortion_model: equidistant\n"
        f"  distortion_coeffs: [{', '.join(map(repr, k))}]\n  intrinsics: [{fx!r}, {fy!r}, {cx!r}, {cy!r}]\n"
        "  resolution: [848, 800]\n  rostopic: /t265/fisheye1/image_raw\n"
    )
    tagslam = kalibr.replace("  rostopic", "  tagtopic: /t265/fisheye1/tags\n  rostopic")
    basalt = {
        "value0": {
            "T_imu_cam": [],
            "intrinsics": [
                {"camera_type": "kb4", "intrinsics": dict(zip(("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"), (*T265_OPENVINS, *k)))}
            ],
            "resolution": [[848, 800]],
        }
    }  # fmt: skip
    orb = (
        '%YAML:1.0\n---\nCamera.type: "KannalaBrandt8"\n'
        f"Camera1.fx: {fx!r}\nCamera1.fy: {fy!r}\nCamera1.cx: {cx!r}\nCamera1.cy: {cy!r}\n"
        + "".join(f"Camera1.k{i + 1}: {v!r}\n" for i, v in enumerate(k))
        + "Camera.width: 848\nCamera.height: 800\n"
    )
    files = {
        "kalibr": ("camchain.yaml", kalibr),
        "tagslam": ("cameras.yaml", tagslam),
        "basalt": ("calibration.json", json.dumps(basalt)),
        "opencv": ("orbslam3.yaml", orb),
        "json": ("camera.json", json.dumps(_t265(T265_OPENVINS, k).to_dict())),
    }
    out = {}
    for fmt, (name, text) in files.items():
        (root / fmt).mkdir()
        (root / fmt / name).write_text(text)
        out[fmt] = (root / fmt / name, ())
    return out


def test_the_same_lens_gives_the_same_figure_from_every_format(tmp_path):
    infos = {fmt: _camera_info(p, *extra) for fmt, (p, extra) in _formats(tmp_path).items()}
    assert {i["format"] for i in infos.values()} >= {"kalibr", "tagslam", "basalt"}
    ref = infos["kalibr"]
    for fmt, info in infos.items():
        for key in ("fov_deg", "image_off_axis_deg"):
            for name, value in ref[key].items():
                assert info[key][name] == pytest.approx(value, abs=1e-6), (fmt, key, name)
        assert info["field_of_view"]["notes"] == ref["field_of_view"]["notes"], fmt
    assert 160 < ref["fov_deg"]["diagonal"] < 175


@pytest.mark.parametrize(
    ("camera", "corners_deg"),
    [
        (EUCM.create(640, 480, 400, 400, 319.5, 239.5, 0.6, 1.1), 57.0),
        (DoubleSphere.create(640, 480, 400, 400, 319.5, 239.5, -0.2, 0.6), 46.2),
    ],
    ids=["eucm", "double_sphere"],
)
def test_unified_models_say_where_their_max_angle_comes_from(tmp_path, camera, corners_deg):
    """camera-info called Double Sphere / EUCM's 129-136 deg max_angle "what the image shows"
    where the image shows 46-57 deg: it is the model's own limit."""
    path = tmp_path / "camera.json"
    path.write_text(json.dumps({**camera.to_dict(), "max_angle": None}))
    info = _camera_info(path)
    assert info["image_off_axis_deg"]["corners"] == pytest.approx(corners_deg, abs=0.1)
    assert info["max_angle_deg"] > 120 and info["max_angle_source"] == "automatic"
    assert "model's own limit" in info["max_angle_rule"]
    r = subprocess.run([sys.executable, "-m", "vispose", "camera-info", str(path)], capture_output=True, text=True)
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("max angle:"))
    assert "what the image shows" not in line and "the model's own limit" in line


@pytest.mark.skipif(not (REALDATA / "calibrations" / "openvins").is_dir(), reason="shared real data absent")
def test_real_t265_files():
    openvins = REALDATA / "calibrations" / "openvins" / "rs_t265.yaml"
    tagslam = REALDATA / "tagslam_test" / "test_21" / "cameras.yaml"
    figures = []
    for path, name in ((openvins, "cam0"), (openvins, "cam1"), (tagslam, "cam0"), (tagslam, "cam1")):
        if not path.is_file():
            pytest.skip(f"{path} absent")
        info = _camera_info(path, "--camera-name", name)
        figures.append(info["fov_deg"]["horizontal"])
        assert info["image_off_axis_deg"]["corners"] < 92, (path, name)
    assert max(figures) - min(figures) < 15 and all(160 < f < 182 for f in figures), figures
