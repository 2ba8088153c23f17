"""Hardening round 3 (issue 25, section 1 and two items of section 4): outputs recognised too
loosely, and the root rule for every path a file names.

An existing output is recognised only by the command's own marker (a run folder's
``.vispose-output.json``) or its own file format (a ``format``/``tool`` key), never by a common
file name or "it parses". Where the issue names a command it runs as a real subprocess: exit
status 2, one line on stderr, no traceback, and the files it would have replaced byte-for-byte
unchanged.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hardening_fixtures import one_line_exit_2, run_cli, write_tiny_scene
from toolkit_fixtures import make_coco

from vispose.output_marker import OUTPUT_MARKER

TIMEOUT_S = 300


def _run(*argv: str, quiet: bool = True) -> subprocess.CompletedProcess[str]:
    return run_cli(*argv, quiet=quiet)


_one_line_exit_2 = one_line_exit_2


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        for p in sorted(root.rglob("*"))
    }


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return write_tiny_scene(tmp_path_factory.mktemp("tiny") / "seq", frames=2, objects=1)


def _coco(seq: Path, tool: str | None = "vispose 0.1", root: str = "images") -> dict[str, Any]:
    """A small COCO file of the tiny scene (``tool``: its ``info.tool``; ``None``: someone
    else's COCO file, with no tool of ours; ``root``: its ``image_root``)."""
    info: dict[str, Any] = {"description": "a COCO file", "image_root": root}
    if tool is not None:
        info["tool"] = tool
    names = sorted(p.name for p in (seq / "images").iterdir())
    return {
        "info": info,
        "images": [
            {"id": i + 1, "file_name": n, "width": 64, "height": 48, "sequence": "seq", "frame_index": i}
            for i, n in enumerate(names)
        ],
        "annotations": [],
        "categories": [{"id": 1, "name": "box"}],
    }


# ------------------------------------------------------------------------ outputs recognised loosely


def test_detect_overlay_into_another_sequences_frames_is_refused(tiny: Any, tmp_path: Path) -> None:
    """A folder of only images is no overlay folder: it may be another sequence's frames."""
    other = tmp_path / "other" / "images"
    other.mkdir(parents=True)
    for n in ("000000.png", "000001.png"):
        (other / n).write_bytes((tiny.root / "images" / "000000.png").read_bytes()[:-1] + b"\x01")
    before = _digest(other)
    err = _one_line_exit_2(_run("vispose", "detect", str(tiny.root / "images"), "--overlay", str(other)))
    assert "folder of detection overlays" in err and str(other) in err
    assert _digest(other) == before


@pytest.mark.parametrize("victim", ["project", "coco"])
def test_detect_json_over_a_project_or_a_coco_file_is_refused(tiny: Any, tmp_path: Path, victim: str) -> None:
    """``vispose detect IMAGES -o annotations.json`` (a COCO export) or ``-o P.vispose.json``:
    the file parses to an object, but it is not a detections file."""
    target = tmp_path / ("p.vispose.json" if victim == "project" else "annotations.json")
    text = tiny.project_path.read_text() if victim == "project" else json.dumps(_coco(tiny.root))
    target.write_text(text)
    err = _one_line_exit_2(_run("vispose", "detect", str(tiny.root / "images"), "-o", str(target)))
    assert "not a detections file written by vispose detect" in err
    assert target.read_text() == text
    assert sorted(p.name for p in tmp_path.iterdir()) == [target.name]  # no .bak, no temporary


def test_stats_json_over_a_project_is_refused(tiny: Any, tmp_path: Path) -> None:
    coco = tmp_path / "annotations.json"
    coco.write_text(json.dumps(_coco(tiny.root)))
    target = tmp_path / "p.vispose.json"
    target.write_text(tiny.project_path.read_text())
    err = _one_line_exit_2(_run("uwhandles", "stats", str(coco), "--json", str(target)))
    assert "not a statistics file written by uwhandles stats" in err
    assert target.read_text() == tiny.project_path.read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["annotations.json", "p.vispose.json"]


#: (command line with {seq} and {out}, the file of another tool that used to make OUT "ours")
RUN_FOLDERS = [
    ("uwhandles split {seq}/../annotations.json --train seq -o {out}", "train.json"),
    ("uwhandles train --train {seq}/../annotations.json -o {out}", "config.yaml"),
    ("uwhandles eval --gt {seq}/../annotations.json --pred {seq}/../pred.json -o {out}", "results.json"),
    (
        "vispose tagslam --images {seq}/images --camera {seq}/camchain.yaml --tags {seq}/tags.yaml -o {out}",
        "camera_poses.yaml",
    ),
    (
        "vispose tagslam --images {seq}/images --camera {seq}/camchain.yaml --tags {seq}/tags.yaml -o {out}",
        "poses.yaml",
    ),
]


@pytest.mark.parametrize(("argv", "name"), RUN_FOLDERS, ids=[f"{a.split()[1]}:{n}" for a, n in RUN_FOLDERS])
def test_a_folder_is_not_a_run_folder_because_of_a_common_file_name(
    tiny: Any, tmp_path: Path, argv: str, name: str
) -> None:
    """TagSLAM's own ``camera_poses.yaml``, someone's ``config.yaml``, ``results.json`` or
    ``train.json``: the folder is refused (naming the file and the marker), nothing touched."""
    (tiny.root.parent / "annotations.json").write_text(json.dumps(_coco(tiny.root, root="seq/images")))
    (tiny.root / "tags.yaml").write_text("tag_family: tag36h11\ndefault_tag_size: 0.05\n")
    (tiny.root.parent / "pred.json").write_text("[]")
    out = tmp_path / "theirs"
    out.mkdir()
    (out / name).write_text("mine: 1\n")
    (out / "notes.txt").write_text("my notes\n")
    before = _digest(out)
    prog, *rest = argv.format(seq=tiny.root, out=out).split()
    _one_line_exit_2(_run(prog, *rest), str(out), name, OUTPUT_MARKER, "delete the folder")
    assert _digest(out) == before


def test_run_folders_and_files_of_our_own_are_recognised_again(tiny: Any, tmp_path: Path) -> None:
    """What a command wrote, it replaces on the next run: split's folder (marked), detect's
    file (its format) and overlays (marked), stats' file (its format), merge's file (its tool)."""
    coco = tmp_path / "annotations.json"
    data = make_coco(n_images=2, sequences=("seq",))  # with annotations: stats has something to count
    data["info"] = {"description": "an export", "tool": "vispose 0.1", "image_root": "images"}
    coco.write_text(json.dumps(data))
    runs = [
        ("uwhandles", "split", str(coco), "--train", "seq", "-o", str(tmp_path / "split")),
        (
            "vispose",
            "detect",
            str(tiny.root / "images"),
            "-o",
            str(tmp_path / "det.json"),
            "--overlay",
            str(tmp_path / "ov"),
        ),
        ("uwhandles", "stats", str(coco), "--json", str(tmp_path / "stats.json")),
        ("uwhandles", "merge", str(coco), "-o", str(tmp_path / "merged.json")),
    ]
    for argv in runs + runs:  # the second round replaces the first round's outputs
        r = _run(*argv)
        assert r.returncode == 0, (argv, r.stderr)
    for folder, kind in (("split", "split folder"), ("ov", "folder of detection overlays")):
        marker = json.loads((tmp_path / folder / OUTPUT_MARKER).read_text())
        assert marker == {"written_by": "vispose", "kind": kind}
    assert json.loads((tmp_path / "det.json").read_text())["format"] == "vispose detections"
    assert json.loads((tmp_path / "stats.json").read_text())["format"] == "uwhandles stats"
    assert json.loads((tmp_path / "merged.json").read_text())["info"]["tool"].startswith("uwhandles merge ")


def test_a_coco_file_of_another_tool_is_not_replaced(tiny: Any, tmp_path: Path) -> None:
    """``merge``/``cull``/``export -o`` replace a COCO file only when one of our tools wrote it
    (its ``info.tool``); someone's own COCO file with images, annotations and info is refused."""
    coco = tmp_path / "annotations.json"
    coco.write_text(json.dumps(_coco(tiny.root)))
    theirs = tmp_path / "theirs.json"
    theirs.write_text(json.dumps(_coco(tiny.root, tool=None)))
    before = theirs.read_bytes()
    err = _one_line_exit_2(_run("uwhandles", "merge", str(coco), "-o", str(theirs)))
    assert "not a COCO file written by vispose" in err
    assert theirs.read_bytes() == before


def test_the_detect_format_is_the_writers(tmp_path: Path) -> None:
    """``vispose detect -o`` recognises exactly the ``format`` its writer puts in the file."""
    from vispose.cli.cmd_detect import DETECTIONS
    from vispose.tagslam.detect_report import DETECTIONS_FORMAT

    probe = tmp_path / "d.json"
    probe.write_text(json.dumps({"format": DETECTIONS_FORMAT}))
    assert DETECTIONS.recognize(probe)
    probe.write_text(json.dumps({"format": "something else", "settings": {}, "images": [], "detections": []}))
    assert not DETECTIONS.recognize(probe)


# ------------------------------------------------------------------- the root rule for named paths


def _scene(tmp_path: Path) -> Any:
    """A fresh tiny scene in ``tmp_path/seq``, and ``tmp_path/outside/evil.ply`` beside it."""
    scene = write_tiny_scene(tmp_path / "seq", frames=2, objects=1)
    (tmp_path / "outside").mkdir()
    (tmp_path / "outside" / "evil.ply").write_bytes((scene.root / "box.ply").read_bytes())
    return scene


@pytest.mark.parametrize("how", ["dotdot", "absolute", "home"])
def test_a_registry_file_outside_its_folder_is_refused(tmp_path: Path, how: str) -> None:
    """``models.yaml`` ``file: ../outside/evil.ply`` (or an absolute path, or ``~``) is refused
    where the project is opened, naming the registry, its line and key; ``--allow-outside``
    accepts it."""
    scene = _scene(tmp_path)
    raw = {"dotdot": "../outside/evil.ply", "absolute": str(tmp_path / "outside" / "evil.ply"), "home": "~/evil.ply"}
    (scene.root / "models.yaml").write_text(f"models:\n  box:\n    file: {raw[how]}\n    units: 1.0\n")
    r = _run("vispose", "project", "info", str(scene.project_path))
    _one_line_exit_2(r, "models.yaml:3", "models.box.file", "--allow-outside")
    if how != "home":
        r = _run("vispose", "project", "info", str(scene.project_path), "--allow-outside")
        assert r.returncode == 0, r.stderr


def test_models_txt_keeps_foreign_paths_but_refuses_local_ones_outside(tmp_path: Path) -> None:
    """The original tool's ``models.txt`` lists absolute paths of another machine: found by
    their tail below the registry's folder as before; an absolute path that exists here outside
    the folder is refused unless ``allow_outside``."""
    from vispose.errors import VisposeError
    from vispose.models import load_registry

    scene = _scene(tmp_path)
    (scene.root / "box" / "mesh").mkdir(parents=True)
    (scene.root / "box" / "mesh" / "box.ply").write_bytes((scene.root / "box.ply").read_bytes())
    reg = scene.root / "models.txt"
    reg.write_text("box /home/someone/models/box/mesh/box.ply\n")
    assert load_registry(reg).get("box").path == (scene.root / "box" / "mesh" / "box.ply").resolve()
    reg.write_text(f"evil {tmp_path / 'outside' / 'evil.ply'}\n")
    with pytest.raises(VisposeError, match=r"models\.txt:1: model 'evil': .*outside the registry's folder"):
        load_registry(reg)
    assert load_registry(reg, allow_outside=True).get("evil").path == tmp_path / "outside" / "evil.ply"


def _textured_obj(folder: Path, mtllib: str = "box.mtl", texture: str = "tex.png") -> Path:
    """A one-triangle OBJ with a material file naming a texture."""
    folder.mkdir(parents=True, exist_ok=True)
    obj = folder / "box.obj"
    obj.write_text(
        f"mtllib {mtllib}\nv 0 0 0\nv 0.05 0 0\nv 0 0.05 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl skin\nf 1/1 2/2 3/3\n"
    )
    (folder / "box.mtl").write_text(f"newmtl skin\nmap_Kd {texture}\n")
    cv2.imwrite(str(folder / "tex.png"), np.full((8, 8, 3), 90, np.uint8))
    return obj


@pytest.mark.parametrize("where", ["mtllib", "texture"])
def test_an_obj_naming_files_outside_its_folder_is_refused(tmp_path: Path, where: str) -> None:
    from vispose.errors import VisposeError
    from vispose.models import load_mesh, obj_references

    outside = tmp_path / "outside"
    _textured_obj(outside)
    mesh = tmp_path / "mesh"
    if where == "mtllib":
        obj = _textured_obj(mesh, mtllib="../outside/box.mtl")
    else:
        obj = _textured_obj(mesh, texture=str(outside / "tex.png"))
    with pytest.raises(VisposeError, match=r"box\.obj: .*points outside its dataset root") as err:
        load_mesh(obj)
    assert "\n" not in str(err.value) and "--allow-outside" in str(err.value)
    assert len(obj_references(obj, allow_outside=True)) == 2
    assert len(load_mesh(obj, allow_outside=True).faces) == 1


def test_a_registry_obj_with_an_outside_texture_is_refused_when_the_project_opens(tmp_path: Path) -> None:
    scene = _scene(tmp_path)
    _textured_obj(tmp_path / "outside")
    _textured_obj(scene.root / "mesh", texture="../../outside/tex.png")
    (scene.root / "models.yaml").write_text("models:\n  box:\n    file: mesh/box.obj\n    units: 1.0\n")
    _one_line_exit_2(_run("vispose", "project", "info", str(scene.project_path)), "box.obj", "texture of box.mtl")


@pytest.mark.parametrize("root", ["../x", "/abs"])
def test_a_coco_image_root_outside_its_folder_is_refused(tmp_path: Path, root: str) -> None:
    """``info.image_root`` of ``../x`` or an absolute path: crops, contact-sheet and merge refuse
    it in one line (naming the key and --allow-outside) and read nothing; merge with
    ``--allow-outside`` carries it on and says that its readers will need the flag too."""
    scene = _scene(tmp_path)
    frames = tmp_path / "x"
    frames.mkdir()
    for n in ("000000.png", "000001.png"):
        (frames / n).write_bytes((scene.root / "images" / n).read_bytes())
    value = "../x" if root == "../x" else str(frames)
    coco = scene.root / "annotations.json"
    coco.write_text(json.dumps(_coco(scene.root, root=value)))
    for argv in (
        ("uwhandles", "crops", str(coco), "-o", str(tmp_path / "crops")),
        ("vispose", "contact-sheet", str(coco), "-o", str(tmp_path / "sheet.png")),
        ("uwhandles", "merge", str(coco), "-o", str(scene.root / "merged.json")),
    ):
        _one_line_exit_2(_run(*argv), "info.image_root", "--allow-outside")
    assert not (tmp_path / "crops").exists() and not (tmp_path / "sheet.png").exists()
    assert not (scene.root / "merged.json").exists()
    r = _run("uwhandles", "merge", str(coco), "-o", str(scene.root / "merged.json"), "--allow-outside", quiet=False)
    assert r.returncode == 0, r.stderr
    assert "outside its folder" in r.stderr and "--allow-outside" in r.stderr


def test_a_texture_is_an_input(tmp_path: Path) -> None:
    """``render -o mesh/tex.png`` over the OBJ's own ``map_Kd`` (or ``contact-sheet -o`` over
    the texture of a category's ``model_file``) is refused in one line; the texture is unchanged."""
    scene = _scene(tmp_path)
    obj = _textured_obj(scene.root / "mesh")
    tex = scene.root / "mesh" / "tex.png"
    before = tex.read_bytes()
    r = _run(
        "vispose", "render", "--camera", str(scene.root / "camchain.yaml"), "--model", str(obj),
        "--T-cam-obj", "0,0,1,1,0,0,0", "-o", str(tex),
    )  # fmt: skip
    _one_line_exit_2(r, "texture", "which this command reads")
    data = _coco(scene.root)
    data["categories"][0]["model_file"] = "mesh/box.obj"
    coco = scene.root / "annotations.json"
    coco.write_text(json.dumps(data))
    _one_line_exit_2(_run("vispose", "contact-sheet", str(coco), "-o", str(tex)), "texture", "which this command reads")
    assert tex.read_bytes() == before


@pytest.mark.parametrize("what", ["folder", "fifo"])
def test_a_folder_or_fifo_where_a_file_is_expected_says_what_it_is(tmp_path: Path, what: str) -> None:
    import os

    scene = _scene(tmp_path)
    target = tmp_path / "reg.yaml"
    if what == "folder":
        target.mkdir()
    else:
        os.mkfifo(target)
    r = _run(
        "vispose", "render", "--camera", str(scene.root / "camchain.yaml"), "--model", "box",
        "--models", str(target), "--T-cam-obj", "0,0,1,1,0,0,0", "-o", str(tmp_path / "out.png"),
    )  # fmt: skip
    said = "is a folder, not a file" if what == "folder" else "is a FIFO (named pipe), not a regular file"
    err = _one_line_exit_2(r, f"models registry {said}")
    assert "not found" not in err


# ------------------------------------------------------------------- projects written elsewhere


def test_place_into_another_folder_is_refused_before_any_work(tmp_path: Path) -> None:
    """``project place -o OTHER/x.vispose.json``: the inputs would lie outside the new file's
    folder, so every later open would need ``--allow-outside``: refused, nothing written."""
    scene = _scene(tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    argv = ("vispose", "project", "place", str(scene.project_path), "--object", "1", "--on-tag", "0")
    err = _one_line_exit_2(
        _run(*argv, "-o", str(other / "x.vispose.json")), "every later open would need --allow-outside"
    )
    assert "points outside" in err and list(other.iterdir()) == []
    r = _run(*argv, "-o", str(scene.root / "x.vispose.json"))  # in its own folder: on to the tag map
    assert "every later open" not in r.stderr


def test_a_project_with_a_second_hard_link_is_refused(tmp_path: Path) -> None:
    """A hard link is a second name, which would have a second lock: every writer refuses it."""
    import os

    scene = _scene(tmp_path)
    os.link(scene.project_path, tmp_path / "twin.vispose.json")
    before = scene.project_path.read_bytes()
    for name in (scene.project_path, tmp_path / "twin.vispose.json"):
        _one_line_exit_2(_run("vispose", "project", "rehash", str(name)), "2 names (hard links)")
    assert scene.project_path.read_bytes() == before
    assert not any(p.name.endswith(".lock") for p in (*tmp_path.iterdir(), *scene.root.iterdir()))


def test_merge_split_and_cull_keep_model_files_resolvable(tmp_path: Path) -> None:
    """A category's ``model_file`` is relative to its COCO file's folder: merge, split and cull
    rewrite it for the folder they write to, so contact-sheet finds the mesh without --models."""
    scene = _scene(tmp_path)
    data = _coco(scene.root)
    data["categories"][0]["model_file"] = "box.ply"
    coco = scene.root / "annotations.json"
    coco.write_text(json.dumps(data))
    outs = {
        "merge": (("uwhandles", "merge", str(coco), "-o", str(tmp_path / "m" / "merged.json")), tmp_path / "m" / "merged.json"),
        "split": (("uwhandles", "split", str(coco), "--train", "seq", "-o", str(tmp_path / "sp")), tmp_path / "sp" / "train.json"),
        "cull": (("vispose", "cull", str(coco), "--frames", "0", "-o", str(tmp_path / "c" / "culled.json")), tmp_path / "c" / "culled.json"),
    }  # fmt: skip
    (tmp_path / "m").mkdir()
    (tmp_path / "c").mkdir()
    for name, (argv, out) in outs.items():
        r = _run(*argv)
        assert r.returncode == 0, (name, r.stderr)
        mf = json.loads(out.read_text())["categories"][0]["model_file"]
        assert (out.parent / mf).resolve() == (scene.root / "box.ply").resolve(), (name, mf)


def test_an_output_inside_a_ros2_bag_folder_is_refused(tmp_path: Path) -> None:
    """--bag names a file or a ROS2 bag folder: writing into the folder is writing into an input."""
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    for name in ("tagslam.yaml", "cameras.yaml"):
        (tmp_path / name).write_text("a: 1\n")
    argv = ["tagslam", "--tagslam-config", str(tmp_path / "tagslam.yaml"), "--cameras", str(tmp_path / "cameras.yaml")]
    _one_line_exit_2(_run("vispose", *argv, "--bag", str(bag), "-o", str(bag / "out")), "lies inside --bag")
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml"]


def test_a_tagslam_folder_is_ours_from_before_its_first_write(tmp_path: Path) -> None:
    """tag SLAM marks its output folder before writing anything: a first run killed (SIGKILL: no
    clean-up runs) while it detects leaves a folder the next run takes as its own."""
    import signal
    import time

    import cv2
    import numpy as np
    from fuzz_loaders import TAGS_SEED
    from paths import ROOT

    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    for i in range(40):  # 752 x 480 noise: seconds of detection, time to kill it
        cv2.imwrite(str(images / f"{i:06d}.png"), rng.integers(0, 255, (480, 752), dtype=np.uint8))
    tags = tmp_path / "tags.yaml"
    tags.write_text(TAGS_SEED)
    camera = ROOT / "tests" / "data" / "calibrations" / "kalibr_camchain.yaml"
    out = tmp_path / "slam"
    argv = ["tagslam", "--images", str(images), "--camera", str(camera), "--tags", str(tags), "-o", str(out), "-q"]
    proc = subprocess.Popen([sys.executable, "-m", "vispose", *argv], stderr=subprocess.DEVNULL)
    t_end = time.monotonic() + 60
    while not (out / OUTPUT_MARKER).is_file() and proc.poll() is None and time.monotonic() < t_end:
        time.sleep(0.02)
    time.sleep(0.3)  # detecting now
    assert proc.poll() is None, "the run ended before its folder was marked"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert json.loads((out / OUTPUT_MARKER).read_text())["kind"] == "tag SLAM output folder"
    second = _run("vispose", *argv[:-1])
    assert "marker" not in second.stderr and "delete the folder" not in second.stderr, second.stderr


def test_a_val_or_test_file_whose_image_root_escapes_is_refused_not_replaced(tmp_path: Path) -> None:
    """train --val / study --test: a recorded image_root outside the file's folder is one line (it
    fell back to the training images without a word); a file recording none still falls back."""
    train, val = tmp_path / "train.json", tmp_path / "val.json"
    data = make_coco(n_images=2, sequences=("seq",))
    data["info"] = {"tool": "vispose 0.1", "image_root": "images"}
    train.write_text(json.dumps(data))
    data["info"] = {"tool": "vispose 0.1", "image_root": "../elsewhere"}
    val.write_text(json.dumps(data))
    for argv in (
        ("uwhandles", "train", "--train", str(train), "--val", str(val), "-o", str(tmp_path / "run")),
        ("uwhandles", "study", "--train", str(train), "--test", str(val), "-o", str(tmp_path / "study")),
    ):
        _one_line_exit_2(_run(*argv), "image_root")
        assert not (tmp_path / "run").exists() and not (tmp_path / "study").exists()

    from vispose.export.coco import recorded_image_root_or

    data["info"] = {"tool": "vispose 0.1"}
    val.write_text(json.dumps(data))
    assert recorded_image_root_or(val, tmp_path / "images") == tmp_path / "images"


def test_a_category_model_file_outside_is_refused_by_eval_and_train(tmp_path: Path) -> None:
    """A COCO category's ``model_file`` is a path a file names: ``eval`` (ADD-S points) and
    ``train`` (reference views) refuse one outside the file's folder in one line (they read it),
    and read it with ``--allow-outside``."""
    pytest.importorskip("torch")
    import shutil

    import yaml
    from train_fixtures import TINY_CONFIG, tiny_dataset, tiny_images

    outside = tmp_path / "outside"
    outside.mkdir()
    data = json.loads(tiny_dataset().read_text())
    src = tiny_dataset().parent
    for cat in data["categories"]:
        shutil.copy(src / cat["model_file"], outside / Path(cat["model_file"]).name)
        cat["model_file"] = f"../outside/{Path(cat['model_file']).name}"
        cat["name"] = f"my_{cat['name']}"  # not a shipped model's name: the model_file is what is read
    gt = tmp_path / "data" / "gt.json"
    gt.parent.mkdir()
    gt.write_text(json.dumps(data))
    preds = tmp_path / "data" / "pred.json"
    preds.write_text("[]")
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(yaml.safe_dump({**TINY_CONFIG, "iterations": 1, "val_every": 1, "checkpoint_every": 1}))
    evaluate = ("uwhandles", "eval", "--gt", str(gt), "--pred", f"none={preds}", "-o", str(tmp_path / "eval"))
    _one_line_exit_2(_run(*evaluate), "model_file", "outside")
    assert _run(*evaluate, "--allow-outside").returncode == 0
    train = ("uwhandles", "train", "--train", str(gt), "--images", str(tiny_images()), "--config", str(cfg))
    _one_line_exit_2(_run(*train, "-o", str(tmp_path / "run")), "model_file", "outside")
    assert _run(*train, "-o", str(tmp_path / "run2"), "--allow-outside").returncode == 0
