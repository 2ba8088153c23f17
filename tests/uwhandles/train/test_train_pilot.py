"""``bench/gpu_pilot.sh --dry-run``: the GPU pilot end to end on a CPU, with moderngl, trimesh,
rtree and zlib-ng hidden as on the GPU machine (so the GPU run needs none of them)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]


@pytest.mark.slow
@pytest.mark.train
def test_gpu_pilot_dry_run_end_to_end(tmp_path: Path, headless_gl: None) -> None:
    out = tmp_path / "out"
    env = {**os.environ, "OUT": str(out), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        ["bash", str(ROOT / "bench" / "gpu_pilot.sh"), "--dry-run"],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["dry_run"] and summary == json.loads((out / "pilot_summary.json").read_text())
    # (a) all seven variants timed, with their peak memory
    bench = summary["train_bench"]["variants"]
    assert len(bench) == 7 and all(v["steps_per_s"] > 0 and v["peak_mem_mb"] > 0 for v in bench.values())
    # (b) two seeds of both variants, trained without rendering (the caches), scored on held-out sequences
    score = json.loads((out / "pilot.json").read_text())
    for v in ("perspective", "perspective_direct"):
        assert summary["pilot"][v]["seeds"] == 2
        for seed in (0, 1):
            run = out / "runs" / f"{v}-s{seed}"
            assert (run / "predictions.json").is_file(), (run.with_suffix(".log")).read_text()[-2000:]
            assert score["runs"][run.name]["n"] > 0
    data = json.loads((out / "data" / "train.json").read_text())
    test = json.loads((out / "data" / "test.json").read_text())
    train_seqs = {i["sequence"] for i in data["images"]}
    assert score["test_sequences"] == sorted({i["sequence"] for i in test["images"]})
    assert not train_seqs & set(score["test_sequences"])  # whole sequences held out
    refs = summary["references"]
    assert refs["Box-only"]["translation_median_cm"] < refs["Constant"]["translation_median_cm"]
    assert refs["Box-only"]["vs_box_only"] == 1.0 and refs["Constant"]["vs_constant"] == 1.0
    assert all(p.suffix == ".jpg" for p in (out / "data" / "images").rglob("*.*"))


def test_training_and_scoring_import_without_the_renderers(tmp_path: Path) -> None:
    """bench/without_modules.py hides a package as the GPU machine lacks it (ModuleNotFoundError,
    submodules too); with moderngl, trimesh, rtree and zlib-ng hidden, the training, prediction,
    metrics and COCO modules still import (they load meshes and GL only to render)."""
    script = tmp_path / "probe.py"
    script.write_text(
        "import uwhandles.train.loop, uwhandles.train.predict, uwhandles.metrics.baselines, uwhandles.synth\n"
        "import vispose.export.coco_read\n"
        "for name in ('trimesh', 'trimesh.sample', 'moderngl'):\n"
        "    try:\n"
        "        __import__(name)\n"
        "    except ModuleNotFoundError as exc:\n"
        "        print('hidden', exc.name)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    hidden = "moderngl,trimesh,rtree,zlib_ng"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "without_modules.py"), hidden, str(script)],
        capture_output=True,
        text=True,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == ["hidden", "trimesh", "hidden", "trimesh", "hidden", "moderngl"]  # the parent first
