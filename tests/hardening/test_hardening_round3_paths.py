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

import pytest
from hardening_fixtures import write_tiny_scene

from vispose.output_marker import OUTPUT_MARKER

TIMEOUT_S = 300


def _run(*argv: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``python -m vispose ...`` or ``python -m uwhandles ...`` (argv[0] names the package)."""
    return subprocess.run(
        [sys.executable, "-m", *argv, "-q"], capture_output=True, text=True, timeout=TIMEOUT_S, cwd=cwd, check=False
    )


def _one_line_exit_2(r: subprocess.CompletedProcess[str], *patterns: str) -> str:
    err = r.stderr.strip()
    assert r.returncode == 2, (r.returncode, r.stdout[-2000:], err)
    assert len(err.splitlines()) == 1 and "Traceback" not in err and "internal error" not in err, err
    for p in patterns:
        assert p in err, err
    return err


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
            {"id": i + 1, "file_name": n, "width": 64, "height": 48, "sequence": "seq"} for i, n in enumerate(names)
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
    coco.write_text(json.dumps(_coco(tiny.root)))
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
