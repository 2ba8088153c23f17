"""tagslam.yaml keys read as TagSLAM reads them: squash (per time, per camera and time, per
camera), tag_id_remap (a remap without a camera applies to every camera), top-level
max_hamming_distance."""

from __future__ import annotations

from pathlib import Path

import pytest
from tagslam_bag_fixtures import CONFIG, T0_NS, write_problem

from vispose.errors import VisposeError
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tagslam_config import load_tagslam_config

SQUASH = """squash:
  - time: "1.000000001"
    tags: [1, 2]
  - time: "2.5"
    camera: cam1
    tags: [3]
  - camera: cam0
    tags: [7]
tag_id_remap:
  - id: 20
    remaps:
      - remap_id: 420
        start_time: 10.0
        end_time: 20.0
      - remap_id: 520
        camera: cam1
        start_time: 15.0
        end_time: 30.0
"""


def test_squash_and_remap_as_tagslam_applies_them(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(CONFIG + SQUASH)
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    s = 1_000_000_001
    assert cfg.squashed(1, "cam0", s) and cfg.squashed(2, "cam1", s) and not cfg.squashed(3, "cam0", s)
    assert cfg.squashed(3, "cam1", 2_500_000_000) and not cfg.squashed(3, "cam0", 2_500_000_000)
    assert cfg.squashed(7, "cam0", 123) and not cfg.squashed(7, "cam1", 123)
    # no camera: every camera; several apply: the last listed wins; outside the ranges: unchanged
    assert cfg.remap(20, "cam0", 12 * 10**9) == 420 and cfg.remap(20, "cam7", 12 * 10**9) == 420
    assert cfg.remap(20, "cam1", 16 * 10**9) == 520 and cfg.remap(20, "cam0", 16 * 10**9) == 420
    assert cfg.remap(20, "cam0", 25 * 10**9) == 20 and cfg.remap(21, "cam0", 12 * 10**9) == 21
    assert not any(k in ("squash", "tag_id_remap") for k in cfg.ignored)


def test_a_squash_entry_without_time_or_camera_is_refused(tmp_path: Path) -> None:
    (tmp_path / "t.yaml").write_text(CONFIG + "squash:\n  - tags: [1]\n")
    with pytest.raises(VisposeError, match="a squash entry needs a time, a camera, or both"):
        load_tagslam_config(tmp_path / "t.yaml")


@pytest.mark.slow
def test_camera_and_time_squash_drop_detections(tmp_path: Path) -> None:
    """Camera squash of tag 0 on cam1 drops every cam1 detection of it (counted as squashed);
    the other camera keeps its own."""
    truth = write_problem(tmp_path, n_stamps=6)
    n_cam1_tag0 = sum(1 for _, c, dets in truth["messages"] if c == 1 for t, *_ in dets if t == 0)
    assert n_cam1_tag0 > 0
    (tmp_path / "tagslam.yaml").write_text(CONFIG + "squash:\n  - camera: cam1\n    tags: [0]\n")
    files = [tmp_path / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    run = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    assert run.drops.squashed == n_cam1_tag0
    assert 0 not in {int(t) for t in run.problem.obs[1].tag} and 0 in {int(t) for t in run.problem.obs[0].tag}
    # time squash on every camera, at one stamp (the detected id)
    (tmp_path / "tagslam.yaml").write_text(
        CONFIG + f'squash:\n  - time: "{T0_NS // 10**9}.{T0_NS % 10**9:09d}"\n    tags: [0]\n'
    )
    run = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    at0 = sum(1 for ns, _, dets in truth["messages"] if ns == T0_NS for t, *_ in dets if t == 0)
    assert run.drops.squashed == at0 > 0
