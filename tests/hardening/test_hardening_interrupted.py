"""Interrupted work (issue 15, section 7): crop sets are written as a whole, stopping or killing
a command with worker processes is quiet, two exports into one output do not race, and a
damaged training cache is rebuilt."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hardening_fixtures import write_tiny_scene
from paths import ROOT

from uwhandles.cli import main as uwh_main
from vispose.cli import main as vp_main


def _tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory, headless_gl: None) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("scene")
    tiny = write_tiny_scene(root, frames=6)
    out = root / "out" / "annotations.json"  # image_root "../images": crops below need --allow-outside
    assert vp_main(["export", str(tiny.project_path), "-o", str(out), "--quiet"]) == 0
    return {"root": root, "coco": out, "project": tiny.project_path}


# -- crop sets ----------------------------------------------------------------------------------------


def test_a_failed_crop_run_leaves_the_earlier_set_whole(scene, tmp_path, monkeypatch):
    crops = tmp_path / "crops"
    assert uwh_main(["crops", str(scene["coco"]), "--allow-outside", "-o", str(crops), "--size", "16", "--quiet"]) == 0
    before = _tree(crops)
    assert json.loads((crops / "crops.json").read_text())["info"]["size"] == 16

    import uwhandles.dataset.crops as crops_mod

    real, calls = crops_mod.run_job, []

    def failing(job):  # the third image fails after two were cropped at the new size
        calls.append(job)
        if len(calls) == 3:
            raise RuntimeError("disk gone")
        return real(job)

    monkeypatch.setattr(crops_mod, "run_job", failing)
    assert uwh_main(["crops", str(scene["coco"]), "--allow-outside", "-o", str(crops), "--size", "24", "--quiet"]) == 1
    assert _tree(crops) == before, "the earlier crop set changed"
    assert not [p for p in crops.iterdir() if p.name.startswith(".") and p.name.endswith((".tmp", ".old"))]


def test_a_crop_run_replaces_the_set_as_a_whole(scene, tmp_path):
    import cv2

    crops = tmp_path / "crops"
    for size in (16, 24):
        assert (
            uwh_main(["crops", str(scene["coco"]), "--allow-outside", "-o", str(crops), "--size", str(size), "--quiet"])
            == 0
        )
        data = json.loads((crops / "crops.json").read_text())
        files = sorted(p.name for p in (crops / "images").iterdir() if not p.name.startswith("."))
        assert files == sorted(Path(im["file_name"]).name for im in data["images"])
        for name in files:
            assert cv2.imread(str(crops / "images" / name)).shape[:2] == (size, size)


def test_crops_into_a_sequence_folder_never_touch_its_frames(scene, tmp_path, capsys):
    """``-o SEQ`` (the folder above images/): the frames are not a crop set, so they stay. The
    CLI's output rule refuses it first; the crop set's staging refuses it too (library call)."""
    from uwhandles.dataset.crop_set import write_crop_set
    from uwhandles.dataset.crops import CropOptions
    from vispose.errors import VisposeError
    from vispose.export.coco_read import load_coco

    before = _tree(scene["root"] / "images")
    rc = uwh_main(["crops", str(scene["coco"]), "--allow-outside", "-o", str(scene["root"]), "--size", "16", "--quiet"])
    assert rc == 2 and "error" in capsys.readouterr().err
    ds = load_coco(scene["coco"])
    with pytest.raises(VisposeError, match="not replacing it"):
        write_crop_set(ds, scene["root"] / "images", scene["root"], CropOptions(size=16, focal=12.0))
    assert _tree(scene["root"] / "images") == before


# -- two exports into one output ------------------------------------------------------------------------


def test_a_second_export_into_a_busy_output_refuses_in_one_line(scene, tmp_path, capsys):
    from vispose.io_utils import OutputLock

    out = tmp_path / "annotations.json"
    code = (
        "import sys, time\nfrom vispose.io_utils import OutputLock\n"
        f"lock = OutputLock({str(out)!r}, 'export').acquire()\nprint('held', flush=True)\ntime.sleep(30)\n"
    )
    holder = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        rc = vp_main(["export", str(scene["project"]), "-o", str(out), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1, err
        assert "another process is writing this export right now" in err and str(out) in err
        assert not out.exists()
    finally:
        holder.kill()
        holder.wait()
    # the holder was killed: the OS released its lock, so the next export runs
    assert vp_main(["export", str(scene["project"]), "-o", str(out), "--quiet"]) == 0
    with OutputLock(out, "export"):
        pass
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".lock")]


def test_an_unwritable_output_folder_is_refused_before_any_work(scene, tmp_path, capsys):
    if os.geteuid() == 0:
        target = Path("/proc/vispose-out/annotations.json")  # root may write anywhere else
    else:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        target = ro / "annotations.json"
    rc = vp_main(["export", str(scene["project"]), "-o", str(target), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    rc = uwh_main(["crops", str(scene["coco"]), "--allow-outside", "-o", str(target.parent / "crops"), "--quiet"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err


# -- stopping commands with workers ----------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_stopping_an_export_with_workers_is_quiet(tmp_path, sig, headless_gl):
    tiny = write_tiny_scene(tmp_path / "s", frames=400)
    out = tmp_path / "o" / "annotations.json"
    argv = ["-m", "vispose", "export", str(tiny.project_path), "-o", str(out), "--workers", "2"]
    argv += ["--masks", str(tmp_path / "o" / "masks")]
    proc = subprocess.Popen(
        [sys.executable, *argv], stderr=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    deadline = time.monotonic() + 60
    staged: list[Path] = []
    while time.monotonic() < deadline and proc.poll() is None:  # until the workers have written masks
        staged = [p for p in (tmp_path / "o").glob(".masks.*.tmp") if len(list(p.iterdir())) > 40]
        if staged:
            break
        time.sleep(0.1)
    assert staged and proc.poll() is None, "the export ended before it could be stopped"
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=30)
    time.sleep(1.0)  # orphaned workers and the resource tracker write after the parent is gone
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.strip() and "frame/s" not in ln]
    assert not any("Traceback" in ln or "BrokenPipe" in ln or "leaked" in ln for ln in lines), "\n".join(lines)
    if sig == signal.SIGTERM:
        assert proc.returncode == 143 and lines[-1] == "vispose: terminated"


# -- training cache -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("damage", ["truncated", "bad CRC", "garbage"])
def test_a_damaged_training_cache_is_rebuilt(tmp_path, damage, capsys):
    from uwhandles.train.references import cached_arrays
    from vispose.progress import set_quiet

    set_quiet(False)
    calls = []

    def compute():
        calls.append(1)
        return {"a": np.arange(5000)}

    first = cached_arrays(tmp_path, "bank", {"k": 1}, compute)
    (path,) = tmp_path.glob("bank-*.npz")
    data = bytearray(path.read_bytes())
    if damage == "truncated":
        data = data[: len(data) // 2]
    elif damage == "bad CRC":
        data[200:260] = b"x" * 60
    else:
        data = bytearray(b"PK\x03\x04" + os.urandom(300))
    path.write_bytes(bytes(data))
    again = cached_arrays(tmp_path, "bank", {"k": 1}, compute)
    assert len(calls) == 2 and np.array_equal(first["a"], again["a"])
    assert "is unreadable; rebuilding it" in capsys.readouterr().err
    with np.load(path) as z:  # rebuilt
        assert np.array_equal(z["a"], first["a"])
