"""Found by bench/tagslam_sweep.py (TagSLAM's test_13 without board_60's pose; test_15 with the
cube's tags off its list and no amnesia): when GTSAM keeps calling the system indeterminate past
the solver's 50 removals, the run ends in one line naming what was removed and how to fix it
(exit status 2), not an internal error; amnesia's per-stamp solve still takes it as a stamp left
without a pose (it is a RuntimeError too)."""

from __future__ import annotations

from pathlib import Path

import pytest
from tagslam_bag_fixtures import write_problem

import vispose.tagslam.rig_graph as rig_graph
from vispose.cli import main
from vispose.errors import VisposeError


def test_endless_indeterminate_system_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    write_problem(tmp_path, n_stamps=4)
    frames = iter(range(1000, 2000))

    def always_indeterminate(*args: object, **kwargs: object) -> None:
        raise RuntimeError("Indeterminate linear system detected while working near variable")

    monkeypatch.setattr(rig_graph, "optimize", always_indeterminate)
    monkeypatch.setattr(rig_graph, "indeterminate", lambda exc: ("frame", next(frames)))
    assert issubclass(rig_graph.IndeterminateMap, VisposeError)
    assert issubclass(rig_graph.IndeterminateMap, RuntimeError)
    files = ["--tagslam-config", "tagslam.yaml", "--cameras", "cameras.yaml", "--camera-poses", "camera_poses.yaml"]
    argv = ["tagslam", *[a if a.startswith("--") else str(tmp_path / a) for a in files]]
    argv += ["--bag", str(tmp_path / "tag_detections.bag"), "-o", str(tmp_path / "out"), "--quiet"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "removed 50 indeterminate variables" in err[0] and "stamp 1000" in err[0]
    assert "internal error" not in err[0] and "give a body a pose" in err[0]
