"""Amnesia and static bodies (issue #26 §2): TagSLAM's ``copyPosesAndReset`` carries a body's pose
by looking it up at the last stamp's time, and a static body's one pose lives at time 0, so no
static body is carried; a static board without a pose is estimated afresh at every stamp and the
result holds the last stamp's estimate (TagSLAM writes its last graph). Checked on the fixture's
bag (tests/fixtures/tagslam_bag_fixtures): the board's pose after all stamps equals the one the
last stamp alone gives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tagslam_bag_fixtures import write_bag, write_problem

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag


def _board(folder: Path) -> np.ndarray:
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    run = run_tagslam_bag(*args, folder / "tag_detections.bag", None, BagOptions(covariances=False))
    return run.result.state.map_T_body[run.static_bodies.index("board")]


def test_a_static_board_without_a_pose_is_not_carried_under_amnesia(tmp_path: Path) -> None:
    runs = {}
    for name in ("all", "last", "batch"):
        folder = tmp_path / name
        truth = write_problem(folder, n_stamps=6, noise_px=0.2)
        if name != "batch":
            (folder / "tagslam.yaml").write_text("amnesia: true\n" + (folder / "tagslam.yaml").read_text())
        if name == "last":  # the same bag with the last stamp only
            last = max(ns for ns, _, _ in truth["messages"])  # type: ignore[attr-defined]
            (folder / "tag_detections.bag").unlink()
            write_bag(folder / "tag_detections.bag", "ros1", [m for m in truth["messages"] if m[0] == last])  # type: ignore[attr-defined]
        runs[name] = _board(folder)
    assert np.linalg.norm(runs["all"][:3, 3] - runs["last"][:3, 3]) < 1e-6
    assert np.allclose(runs["all"][:3, :3], runs["last"][:3, :3], atol=1e-5)  # the solver's tolerance
    # what every stamp's views give (the batch) is another pose: the test can tell a carry
    assert np.linalg.norm(runs["batch"][:3, 3] - runs["last"][:3, 3]) > 1e-4
