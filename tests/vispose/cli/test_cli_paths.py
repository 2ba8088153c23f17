"""No command destroys an input (vispose.cli.paths, checked by the CLI framework before any
command runs): an output that is, holds or lies inside a path the command reads is refused in
one line naming both, exit status 2, every input byte-for-byte unchanged; an existing output of
another kind than the command writes is refused the same way."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from hardening_fixtures import write_tiny_scene

from uwhandles.cli import main as uwhandles_main
from vispose.cli import main as vispose_main
from vispose.cli.framework import build_parser
from vispose.cli.paths import check_paths
from vispose.errors import VisposeError

MAINS = {"vispose": vispose_main, "uwhandles": uwhandles_main}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    """A sequence folder ``seq/`` holding every kind of input: frames, calibration, poses,
    models, a mesh, a project, a COCO export, predictions, a checkpoint, configs."""
    root = tmp_path_factory.mktemp("paths") / "seq"
    scene = write_tiny_scene(root, frames=2, objects=1)
    images = sorted(p.name for p in (root / "images").iterdir())
    coco = {
        "info": {"description": "VisPose COCO 6D export", "tool": "vispose", "image_root": "images"},
        "images": [{"id": i + 1, "file_name": n, "width": 64, "height": 48} for i, n in enumerate(images)],
        "annotations": [],
        "categories": [{"id": 1, "name": "box"}],
    }
    (root / "annotations.json").write_text(json.dumps(coco))
    (root / "pred.json").write_text("[]")
    (root / "quality.csv").write_text("image,rms_px\n")
    (root / "clicks.csv").write_text("image,u,v,x_obj,y_obj,z_obj\n")
    (root / "tags.yaml").write_text("family: tag36h11\n")
    (root / "best.pt").write_bytes(b"not really a checkpoint")
    (root / "train.yaml").write_text("iterations: 1\n")
    assert scene.project_path == root / "scene.vispose.json"
    return root


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
        for p in sorted(root.rglob("*"))
    }


#: (program, argv with {seq} for the sequence folder, the input the output names)
CASES = [
    # export: the project, and every input the project names
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/scene.vispose.json", "scene.vispose.json"),
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/camera_poses.csv", "camera_poses.csv"),
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/camchain.yaml", "camchain.yaml"),
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/models.yaml", "models.yaml"),
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/box.ply", "box.ply"),
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/images/000000.png", "images"),
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/../x.json --masks {seq}/images", "images"),
    ("vispose", "export {seq}/scene.vispose.json -o {seq}/../x.json --bop {seq}", "scene.vispose.json"),
    ("vispose", "export {seq}/./images/../scene.vispose.json -o {seq}/link.json", "scene.vispose.json"),
    # cull, contact sheet
    ("vispose", "cull {seq}/annotations.json --frames 0 -o {seq}/annotations.json", "annotations.json"),
    ("vispose", "cull {seq}/annotations.json --from-quality {seq}/quality.csv -o {seq}/quality.csv", "quality.csv"),
    ("vispose", "contact-sheet {seq}/annotations.json -o {seq}/annotations.json", "annotations.json"),
    ("vispose", "contact-sheet {seq}/annotations.json -o {seq}/images/000001.png", "images"),
    # render, perspective: their input image
    (
        "vispose",
        "render --camera {seq}/camchain.yaml --model {seq}/box.ply --T-cam-obj 0,0,1,1,0,0,0 "
        "--image {seq}/images/000000.png -o {seq}/images/000000.png",
        "images/000000.png",
    ),
    (
        "vispose",
        "render --camera {seq}/camchain.yaml --model {seq}/box.ply --T-cam-obj 0,0,1,1,0,0,0 -o {seq}/box.ply",
        "box.ply",
    ),
    (
        "vispose",
        "perspective {seq}/images/000000.png --camera {seq}/camchain.yaml --pixel 30,20 -o {seq}/images/000000.png",
        "images/000000.png",
    ),
    (
        "vispose",
        "perspective {seq}/images/000000.png --camera {seq}/camchain.yaml --pixel 30,20 -o {seq}/camchain.yaml",
        "camchain.yaml",
    ),
    # tag SLAM, detect: the images or the sequence folder
    (
        "vispose",
        "tagslam --images {seq}/images --camera {seq}/camchain.yaml --tags {seq}/tags.yaml -o {seq}/images",
        "images",
    ),
    ("vispose", "tagslam --images {seq}/images --camera {seq}/camchain.yaml --tags {seq}/tags.yaml -o {seq}", "images"),
    (
        "vispose",
        "tagslam --images {seq}/images --camera {seq}/camchain.yaml --tags {seq}/tags.yaml -o {seq}/images/slam",
        "images",
    ),
    ("vispose", "detect {seq}/images --overlay {seq}/images", "images"),
    ("vispose", "detect {seq}/images -o {seq}/images/000000.png", "images"),
    # projects
    (
        "vispose",
        "project new --images {seq}/images --camera {seq}/camchain.yaml --poses {seq}/camera_poses.csv "
        "-o {seq}/camera_poses.csv --force",
        "camera_poses.csv",
    ),
    (
        "vispose",
        "project new --images {seq}/images --camera {seq}/camchain.yaml --poses {seq}/camera_poses.csv "
        "-o {seq}/images/p.vispose.json",
        "images",
    ),
    (
        "vispose",
        "project place {seq}/scene.vispose.json --object 1 --points {seq}/clicks.csv -o {seq}/clicks.csv",
        "clicks.csv",
    ),
    ("vispose", "project refine {seq}/scene.vispose.json -o {seq}/camchain.yaml", "camchain.yaml"),
    (
        "vispose",
        "annotate --images {seq}/images --camera {seq}/camchain.yaml --poses {seq}/camera_poses.csv -o {seq}/camchain.yaml",
        "camchain.yaml",
    ),
    # the toolkit
    ("uwhandles", "crops {seq}/annotations.json -o {seq}", "annotations.json"),
    ("uwhandles", "crops {seq}/annotations.json -o {seq}/images", "images"),
    ("uwhandles", "merge {seq}/annotations.json -o {seq}/annotations.json", "annotations.json"),
    ("uwhandles", "split {seq}/annotations.json --train seq -o {seq}", "annotations.json"),
    ("uwhandles", "stats {seq}/annotations.json --json {seq}/annotations.json", "annotations.json"),
    (
        "uwhandles",
        "predict {seq}/annotations.json --checkpoint {seq}/best.pt -o {seq}/annotations.json",
        "annotations.json",
    ),
    ("uwhandles", "predict {seq}/annotations.json --checkpoint {seq}/best.pt -o {seq}/best.pt", "best.pt"),
    (
        "uwhandles",
        "baseline --train {seq}/annotations.json --gt {seq}/pred.json -o {seq}/annotations.json",
        "annotations.json",
    ),
    ("uwhandles", "eval --gt {seq}/annotations.json --pred m={seq}/pred.json -o {seq}", "annotations.json"),
    ("uwhandles", "eval --gt {seq}/annotations.json --pred {seq}/pred.json -o {seq}/pred.json", "pred.json"),
    ("uwhandles", "train --train {seq}/annotations.json -o {seq}", "annotations.json"),
    ("uwhandles", "train --train {seq}/annotations.json --config {seq}/train.yaml -o {seq}/train.yaml", "train.yaml"),
    ("uwhandles", "study --train {seq}/annotations.json --test {seq}/annotations.json -o {seq}/images", "images"),
    ("uwhandles", "synth {seq} --camera {seq}/camchain.yaml", "camchain.yaml"),
]


@pytest.mark.parametrize(("prog", "argv", "named"), CASES, ids=[f"{p} {a.split()[0]}:{n}" for p, a, n in CASES])
def test_an_output_naming_an_input_is_refused_and_nothing_changes(data, capsys, prog, argv, named):
    seq = data
    if "link.json" in argv:  # the same project through a symlink and `..`
        (seq / "link.json").unlink(missing_ok=True)
        (seq / "link.json").symlink_to(seq / "scene.vispose.json")
    before = _digest(seq)
    args = [a.format(seq=seq) for a in argv.split()] + ["-q"]
    assert MAINS[prog](args) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    assert "which this command reads" in err, err
    out = args[args.index("-o") + 1] if "-o" in args else next(a for a in args[1:] if a.startswith(str(seq)))
    if "--masks" in args or "--bop" in args or "--overlay" in args or "--json" in args:
        flag = next(f for f in ("--masks", "--bop", "--overlay", "--json") if f in args)
        out = args[args.index(flag) + 1]
    assert out in err, err
    assert named.split("/")[0] in err, err
    assert _digest(seq) == before


def test_every_command_with_an_output_is_in_the_table():
    """A new command that writes something needs its rows here (and its declarations)."""
    covered = {(p, a.split()[0]) for p, a, _ in CASES}
    for prog, package in (("vispose", "vispose.cli"), ("uwhandles", "uwhandles.cli")):
        parser = build_parser(prog, package, "")
        sub = next(a for a in parser._actions if a.choices and isinstance(a.choices, dict))
        for name, p in sub.choices.items():
            writes = any(
                a.dest in ("output", "out", "masks", "bop", "overlay", "json", "plots") and a.nargs != 0
                for a in p._actions
            )
            nested = any(a.choices and isinstance(a.choices, dict) for a in p._actions)
            # demo reads nothing of the user's: its existing-output check is in the next table
            if (writes or nested) and (prog, name) != ("uwhandles", "demo"):
                assert (prog, name) in covered, f"{prog} {name} writes files but has no row in CASES"


def _check(prog: str, argv: str, seq: Path) -> None:
    package = f"{prog}.cli"
    args = build_parser(prog, package, "").parse_args([a.format(seq=seq) for a in argv.split()])
    check_paths(args)


@pytest.mark.parametrize(
    ("prog", "argv", "prepare"),
    [
        ("vispose", "export {seq}/scene.vispose.json -o {seq}/../notes.txt", "file"),
        ("vispose", "export {seq}/scene.vispose.json -o {seq}/../other.json", "project"),
        ("vispose", "export {seq}/scene.vispose.json -o {seq}/../x.json --masks {seq}/../mine", "folder"),
        ("vispose", "cull {seq}/annotations.json -o {seq}/../other.json", "project"),
        (
            "vispose",
            "render --camera {seq}/camchain.yaml --model box --T-cam-obj 0,0,1,1,0,0,0 -o {seq}/../notes.txt",
            "file",
        ),
        (
            "vispose",
            "project new --images {seq}/images --camera {seq}/camchain.yaml --poses {seq}/camera_poses.csv "
            "-o {seq}/../coco.json",
            "coco",
        ),
        ("vispose", "tagslam --images {seq}/images --camera {seq}/camchain.yaml -o {seq}/../mine", "folder"),
        ("uwhandles", "crops {seq}/annotations.json -o {seq}/../mine", "folder"),
        ("uwhandles", "demo -o {seq}/../mine", "folder"),
        ("uwhandles", "train --train {seq}/annotations.json -o {seq}/../mine", "folder"),
        ("uwhandles", "predict {seq}/annotations.json --checkpoint {seq}/best.pt -o {seq}/../other.json", "project"),
        ("uwhandles", "stats {seq}/annotations.json --json {seq}/../notes.txt", "file"),
        ("uwhandles", "split {seq}/annotations.json --train seq -o {seq}/../notes.txt", "file"),
    ],
)
def test_an_existing_output_of_another_kind_is_refused(data, tmp_path, prog, argv, prepare):
    seq = tmp_path / "seq"
    seq.symlink_to(data, target_is_directory=True)
    other = tmp_path
    (other / "notes.txt").write_text("my notes")
    (other / "other.json").write_text((data / "scene.vispose.json").read_text())
    (other / "coco.json").write_text((data / "annotations.json").read_text())
    (other / "mine").mkdir()
    (other / "mine" / "annotations.json").write_text("mine")
    (other / "mine" / "summary.json").write_text("{}")
    before = _digest(other / "mine"), (other / "notes.txt").read_bytes()
    with pytest.raises(VisposeError, match=r"exists and is .*refusing to replace it") as err:
        _check(prog, argv, seq)
    assert "\n" not in str(err.value)
    assert (_digest(other / "mine"), (other / "notes.txt").read_bytes()) == before


@pytest.mark.parametrize(
    ("prog", "argv"),
    [
        ("vispose", "export {seq}/scene.vispose.json -o {seq}/../coco.json --masks {seq}/../empty --bop {seq}/../new"),
        (
            "vispose",
            "project new --images {seq}/images --camera {seq}/camchain.yaml --poses {seq}/camera_poses.csv -o {seq}/../other.json",
        ),
        (
            "vispose",
            "project new --images {seq}/images --camera {seq}/camchain.yaml --poses {seq}/camera_poses.csv -o {seq}/../coco.json --force",
        ),
        ("vispose", "export {seq}/scene.vispose.json -o {seq}/annotations.json"),
        ("vispose", "render --camera {seq}/camchain.yaml --model box --T-cam-obj 0,0,1,1,0,0,0 -o {seq}/../old.png"),
        ("uwhandles", "crops {seq}/annotations.json -o {seq}/../crops"),
        ("uwhandles", "train --train {seq}/annotations.json -o {seq}/../run"),
        ("uwhandles", "train --train {seq}/annotations.json --images {seq} -o {seq}/../run"),
        ("uwhandles", "stats {seq}/annotations.json --json"),
        ("uwhandles", "demo -o {seq}/../empty"),
    ],
)
def test_what_the_command_writes_itself_is_accepted(data, tmp_path, prog, argv):
    """Our own earlier outputs, empty folders and new paths pass the check (an export beside
    the frames, a run folder beside the image root), and --force takes another kind of file.
    The earlier outputs are made where the cases name them, beside the sequence (``{seq}/..``)."""
    from uwhandles.dataset.crop_set import DESCRIPTION
    from uwhandles.train import RUN_FOLDER_KIND
    from vispose.output_marker import mark_output

    beside = data.parent
    (beside / "other.json").write_text((data / "scene.vispose.json").read_text())
    (beside / "coco.json").write_text((data / "annotations.json").read_text())
    (beside / "empty").mkdir(exist_ok=True)
    (beside / "crops").mkdir(exist_ok=True)
    (beside / "crops" / "crops.json").write_text(json.dumps({"info": {"description": DESCRIPTION}}))
    (beside / "run").mkdir(exist_ok=True)
    (beside / "run" / "metrics.jsonl").write_text("")
    mark_output(beside / "run", RUN_FOLDER_KIND)
    (beside / "old.png").write_bytes((data / "images" / "000000.png").read_bytes())
    try:
        _check(prog, argv, data)
    finally:  # the next case of the module's sequence starts without them
        for name in ("other.json", "coco.json", "old.png"):
            (beside / name).unlink()


def test_declarations_are_easy_to_extend():
    """A new argument is declared where it is added; the framework checks it with no other change."""
    import argparse

    from vispose.cli.framework import add_output
    from vispose.cli.paths import FOLDER, add_input, declared

    p = argparse.ArgumentParser()
    add_input(p, ["--frames"], kind=FOLDER)
    add_input(p, ["things"], nargs="+")
    add_output(p, help="out")
    args = p.parse_args(["a", "b", "--frames", "f", "-o", "f/x"])
    inputs, outputs = declared(args)
    assert [(i.label, str(i.path), i.kind) for i in inputs] == [
        ("--frames", "f", "folder"),
        ("THINGS", "a", "file"),
        ("THINGS", "b", "file"),
    ]
    assert [(label, str(path)) for label, path, _ in outputs] == [("-o/--output", "f/x")]
    with pytest.raises(VisposeError, match="lies inside --frames f"):
        check_paths(args)
