"""Readers as strict as the loaders (issue 15, section 5): each bad input that used to end in an
internal error (exit 1 and a log) or be accepted silently is one line naming the file, exit 2.

The COCO cases run every command that reads a COCO export (``stats``, ``crops``, ``split``,
``merge``, ``cull``, ``contact-sheet``) on one tiny real export with one field edited.
"""

from __future__ import annotations

import copy
import json
import struct
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hardening_fixtures import exported_scene

from uwhandles.cli import main as uwh_main
from vispose.cli import main as vp_main
from vispose.errors import VisposeError


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory, headless_gl: None) -> dict[str, Any]:
    """A tiny project and its COCO export (image_root absolute, so edited copies find the frames)."""
    return exported_scene(tmp_path_factory.mktemp("scene"))


def _one_line_exit_2(capsys: pytest.CaptureFixture[str], rc: int, pattern: str) -> str:
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert pattern in err, err
    return err


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def edit(d: dict[str, Any]) -> None:
        node: Any = d
        keys = [int(k) if k.isdigit() else k for k in path.split(".")]
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return edit


COCO_CASES = {
    "NaN world_T_cam": (_set("images.0.world_T_cam", [float("nan")] * 7), "images[0].world_T_cam"),
    "visib_fract high": (_set("annotations.0.visib_fract", "high"), "annotations[0].visib_fract"),
    "visib_fract NaN": (_set("annotations.0.visib_fract", float("nan")), "annotations[0].visib_fract"),
    "visib_fract 7": (_set("annotations.0.visib_fract", 7), "annotations[0].visib_fract"),
    "id 1e30": (_set("annotations.0.id", 1e30), "annotations[0].id"),
    "RLE 1e5 squared": (
        _set("annotations.0.segmentation", {"size": [100000, 100000], "counts": "g]12Wb1"}),
        "segmentation.size",
    ),
    "RLE counts wrong total": (_set("annotations.0.segmentation", {"size": [48, 64], "counts": [5, 3]}), "counts"),
    "int model_file": (_set("categories.0.model_file", 5), "categories[0].model_file"),
    "camera_id list": (_set("images.0.camera_id", []), "camera_id"),
    "bbox string": (_set("annotations.0.bbox", [1, 2, "x", 4]), "annotations[0].bbox"),
    "bbox negative": (_set("annotations.0.bbox", [1, 2, -5, 4]), "annotations[0].bbox"),
    "no categories": (_set("categories", []), "category_id"),
}

COCO_COMMANDS: dict[str, Callable[[Path, Path], int]] = {
    "stats": lambda c, o: uwh_main(["stats", str(c), "--quiet"]),
    "crops": lambda c, o: uwh_main(["crops", str(c), "-o", str(o / "crops"), "--size", "16", "--quiet"]),
    "split": lambda c, o: uwh_main(["split", str(c), "--train", "tiny", "-o", str(o / "split"), "--quiet"]),
    "merge": lambda c, o: uwh_main(["merge", str(c), "-o", str(o / "merged.json"), "--quiet"]),
    "cull": lambda c, o: vp_main(["cull", str(c), "--frames", "0-1", "-o", str(o / "culled.json"), "--quiet"]),
    "contact-sheet": lambda c, o: vp_main(["contact-sheet", str(c), "-o", str(o / "sheet.png"), "--quiet"]),
}


@pytest.mark.parametrize("command", sorted(COCO_COMMANDS))
@pytest.mark.parametrize("case", sorted(COCO_CASES))
def test_every_coco_command_refuses_a_bad_field(scene, tmp_path, capsys, case, command):
    edit, key = COCO_CASES[case]
    coco = copy.deepcopy(scene["coco"])
    edit(coco)
    path = tmp_path / "annotations.json"
    path.write_text(json.dumps(coco))
    rc = COCO_COMMANDS[command](path, tmp_path)
    err = _one_line_exit_2(capsys, rc, key)
    assert str(path) in err


@pytest.mark.parametrize("command", sorted(COCO_COMMANDS))
def test_a_json_integer_of_5000_digits_is_one_line(scene, tmp_path, capsys, command):
    path = tmp_path / "annotations.json"
    text = json.dumps(scene["coco"], separators=(",", ":"))
    path.write_text(text.replace('"id":1,', '"id":' + "1" * 5000 + ",", 1))
    _one_line_exit_2(capsys, COCO_COMMANDS[command](path, tmp_path), "malformed JSON: Exceeds the limit")


def test_project_with_a_huge_integer_is_one_line(scene, tmp_path, capsys):
    path = tmp_path / "big.vispose.json"
    path.write_text(scene["project"].read_text().replace('"id": 1', '"id": ' + "1" * 5000, 1))
    rc = vp_main(["export", str(path), "-o", str(tmp_path / "e.json"), "--quiet"])
    _one_line_exit_2(capsys, rc, "malformed JSON")


def test_cull_writes_only_what_the_loader_reads(scene, tmp_path):
    """Every cull of a valid export loads again (frames kept, none kept of a sequence). The copy
    lies away from the scene's frames, so its image_root climbs out: --allow-outside."""
    from vispose.export.coco_read import load_coco

    src = tmp_path / "annotations.json"
    src.write_text(json.dumps(scene["coco"]))
    n = len(scene["coco"]["images"])
    for frames in ("0", "0-1", f"{n - 2}-{n - 1}", "1,3"):
        out = tmp_path / f"culled_{frames}.json"
        args = ["cull", str(src), "--frames", frames, "-o", str(out), "--quiet", "--allow-outside"]
        assert vp_main(args) == 0
        load_coco(out)


# -- pose CSV ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("row", "pattern"),
    [
        ("x" * 200_000 + ",0,0,1,1,0,0,0", "malformed CSV: field larger than field limit"),
        ("a.png,1e300,0,1,1,0,0,0", "pose translation beyond"),
        ("a.png,1_000,0,1,1,0,0,0", "must be numbers"),
        ("a.png,0x10,0,1,1,0,0,0", "must be numbers"),
        ("a.png,inf,0,1,1,0,0,0", "NaN or infinite"),
    ],
)
def test_pose_csv_refuses(tmp_path, row, pattern):
    from vispose.poses import load_pose_csv

    p = tmp_path / "poses.csv"
    p.write_text("image,x,y,z,qw,qx,qy,qz\nb.png,0,0,1,1,0,0,0\n" + row + "\n")
    with pytest.raises(VisposeError, match=pattern) as info:
        load_pose_csv(p)
    assert str(p) in str(info.value) and ":3:" in str(info.value)


def test_sphere_of_a_huge_translation_is_out_of_view():
    import numpy as np
    from hardening_fixtures import CAMERA

    from vispose.render.bounds import sphere_rect

    assert sphere_rect(CAMERA, np.array([1e300, 0.0, 1e300]), 0.1) is None


# -- meshes and images ---------------------------------------------------------------------------


def _ply(face: tuple[int, int, int]) -> str:
    head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
    head += "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    return head + "0 0 0\n1 0 0\n0 1 0\n3 {} {} {}\n".format(*face)


@pytest.mark.parametrize("face", [(0, 1, 99), (0, 1, -1)])
def test_ply_face_index_out_of_range(tmp_path, face):
    from vispose.models import load_mesh

    p = tmp_path / "bad.ply"
    p.write_text(_ply(face))
    with pytest.raises(VisposeError, match=f"naming vertex {max(face) if face[2] > 0 else -1}"):
        load_mesh(p)


def png_header(width: int, height: int) -> bytes:
    """A PNG whose header claims ``width x height`` (its pixel data is one empty row)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00")) + chunk(b"IEND", b"")


def test_a_40000_squared_png_is_refused_before_decoding(tmp_path):
    from vispose.sequence import load_image

    p = tmp_path / "000000.png"
    p.write_bytes(png_header(40000, 40000))
    for expect in (None, (64, 48)):
        with pytest.raises(VisposeError, match=r"image is too large to read .*1600000000 pixels"):
            load_image(p, expect_size=expect)
    p.write_bytes(png_header(13000, 13000))  # under PIL's bomb limit, over ours
    with pytest.raises(VisposeError, match="image is 13000x13000, more than the limit of 144 megapixels"):
        load_image(p)
    with pytest.raises(VisposeError, match="13000x13000 but the calibration is 64x48"):
        load_image(p, expect_size=(64, 48))


def test_a_9000_squared_texture_is_refused(tmp_path):
    from vispose.models import load_mesh

    (tmp_path / "big.png").write_bytes(png_header(9000, 9000))
    (tmp_path / "m.mtl").write_text("newmtl mat\nmap_Kd big.png\n")
    obj = "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl mat\nf 1/1 2/2 3/3\n"
    (tmp_path / "m.obj").write_text(obj)
    with pytest.raises(VisposeError, match="texture is 9000x9000"):
        load_mesh(tmp_path / "m.obj")


# -- outputs ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("command", ["render", "perspective"])
def test_an_image_output_of_another_type_is_refused_before_work(scene, tmp_path, capsys, command):
    root = scene["root"]
    out = tmp_path / "out.yaml"
    if command == "render":
        argv = ["render", "--camera", str(root / "camchain.yaml"), "--model", str(root / "box.ply")]
        argv += ["--T-cam-obj", "0,0,1,1,0,0,0", "-o", str(out)]
    else:
        argv = ["perspective", str(root / "images" / "000000.png"), "--camera", str(root / "camchain.yaml")]
        argv += ["--pixel", "31,23", "-o", str(out)]
    err = _one_line_exit_2(capsys, vp_main([*argv, "--quiet"]), "cannot write an image as '.yaml'")
    assert str(out) in err and not out.exists()


def test_a_full_disk_names_the_file(scene, tmp_path, capsys, monkeypatch):
    """ENOSPC while writing: one line naming the file, exit 2 (not an internal error)."""
    import errno
    import os

    real_fsync = os.fsync

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "out.png"))

    monkeypatch.setattr(os, "fsync", full)
    root = scene["root"]
    argv = ["render", "--camera", str(root / "camchain.yaml"), "--model", str(root / "box.ply")]
    rc = vp_main([*argv, "--T-cam-obj", "0,0,1,1,0,0,0", "-o", str(tmp_path / "out.png"), "--quiet"])
    monkeypatch.setattr(os, "fsync", real_fsync)
    err = _one_line_exit_2(capsys, rc, "No space left on device")
    assert str(tmp_path / "out.png") in err
    assert not list(tmp_path.glob(".out.png.*"))  # the temporary is gone
