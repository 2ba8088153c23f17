"""Found by bench/tagslam_sweep.py (TagSLAM's test_8 with ``minimum_tag_area: 3000``; test_2 and
test_8 with ``amnesia: true``): an estimated extrinsic's marginal from an ill-conditioned system
came out not positive definite and writing camera_poses.yaml stopped on it (an internal error,
``LinAlgError: Matrix is not positive definite``). It is now left out and said so on the
``covariances skipped`` line; the run writes its files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from paths import REALDATA

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag

TEST_8 = REALDATA / "tagslam_test" / "test_8"


@pytest.mark.slow
@pytest.mark.skipif(not TEST_8.is_dir(), reason="TagSLAM regression data (shared/realdata) absent")
def test_non_positive_extrinsic_covariance_is_skipped_and_said(tmp_path: Path) -> None:
    cfg = yaml.safe_load((TEST_8 / "tagslam.yaml").read_text())
    cfg["tagslam_parameters"]["minimum_tag_area"] = 3000.0
    (tmp_path / "tagslam.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    run = run_tagslam_bag(
        tmp_path / "tagslam.yaml",
        TEST_8 / "cameras.yaml",
        TEST_8 / "camera_poses.yaml",
        TEST_8 / "tag_detections.bag.bz2",
        tmp_path / "out",
        BagOptions(),
    )
    skipped = [s for s in run.result.covariance_skipped if "not positive definite" in s]
    assert skipped and "extrinsics" in skipped[0]
    assert "covariances skipped: camera" in run.summary()
    assert (tmp_path / "out" / "camera_poses.yaml").is_file()
    for c, cov in run.result.extrinsic_cov.items():  # the ones kept are covariances
        assert np.linalg.eigvalsh(cov)[0] > 0, c
