"""The odometry's weight against the tags is TagSLAM's: on TagSLAM's test_11 (stereo, VIO odometry,
3,013 of 4,500 stamps without a tag) and test_21 (approximate sync, odometry at 30 Hz matched to
5 Hz stamps), the rig's per-stamp marginal covariance equals the one TagSLAM published with its
reference trajectory (``/tagslam/odom/body_rig``'s ``pose.covariance``: GTSAM's marginal, rotation
first, as TagSLAM's ``make_odom`` copies it). The marginal compared is the exact one, before
:func:`vispose.tagslam.ambiguity.inflate_ambiguous_stamps` widens single-tag stamps by their
other IPPE minimum (TagSLAM does not). Measured: median ratio ours / TagSLAM's 1.004 (position)
and 1.002 (rotation) on test_11, within 5 % at 98.6 % of the stamps (max 1.07); 0.991 / 0.993 on
test_21, within 3 % at 99.3 %. An odometry noise off by a constant factor moves the odometry-only
stamps' sigmas by about that factor (checked: ``[min, max] * 2 dt^2`` and ``dt`` 0.7x each fail
both). Skipped where the shared real data is absent."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from paths import REALDATA

import vispose.tagslam.covariance as covariance
from vispose.tagslam.bag import iter_messages, open_bag
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tum import pose_sigmas

SUITE = REALDATA / "tagslam_test"


def _published_sigmas(reference: Path) -> dict[int, tuple[float, float]]:
    """``{stamp_ns: (position sigma m, rotation sigma deg)}`` of TagSLAM's published rig covariance."""
    out = {}
    with open_bag(reference, 1 << 32) as reader:
        conns = [c for c in reader.connections if c.topic == "/tagslam/odom/body_rig"]
        for _, _, msg in iter_messages(reader, conns, reference):
            ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            out[ns] = pose_sigmas(np.asarray(msg.pose.covariance, dtype=np.float64).reshape(6, 6))
    return out


def _suite_test(test: str) -> Path:
    """The suite's test folder, skipping where the shared real data is absent."""
    folder = SUITE / test
    if not (folder / "reference.bag.bz2").exists():
        pytest.skip(f"{folder} absent (shared real data)")
    return folder


def _sigma_ratios(folder: Path) -> np.ndarray:
    """Per stamp both solves pose (at least 98 % of TagSLAM's), ours / TagSLAM's published
    rig sigma: ``(N, 2)``, position then rotation."""
    config, cameras, poses, bag = (
        folder / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag.bz2")
    )
    run = run_tagslam_bag(config, cameras, poses, bag, None, BagOptions())
    ours = {int(run.stamps_ns[s]): pose_sigmas(c) for s, c in run.result.rig_cov.items()}
    theirs = _published_sigmas(folder / "reference.bag.bz2")
    common = sorted(set(ours) & set(theirs))
    assert len(common) >= 0.98 * len(theirs)
    return np.array([[o / t for o, t in zip(ours[s], theirs[s])] for s in common])


@pytest.mark.slow
@pytest.mark.parametrize(("test", "within", "share"), [("test_11", 0.05, 0.97), ("test_21", 0.03, 0.97)])
def test_per_stamp_sigma_is_tagslams(monkeypatch: pytest.MonkeyPatch, test: str, within: float, share: float) -> None:
    folder = _suite_test(test)
    monkeypatch.setattr(covariance, "inflate_ambiguous_stamps", lambda *_a, **_k: (0, 0))
    ratio = _sigma_ratios(folder)  # position, rotation
    assert np.all(np.abs(np.median(ratio, axis=0) - 1.0) < 0.015), np.median(ratio, axis=0)
    assert np.mean(np.all(np.abs(ratio - 1.0) < within, axis=1)) >= share


@pytest.mark.slow
@pytest.mark.parametrize("test", ["test_11", "test_21"])
def test_the_ippe_widening_leaves_stamps_the_odometry_holds_at_tagslams_sigma(test: str) -> None:
    """The outputs' sigma, after the widening: a single-tag stamp's other IPPE minimum (10-30
    degrees away) is scored by the odometry links to its neighbours too, which rule it out
    (vispose/tagslam/ambiguity.py, ``link_chi2``). Measured: no stamp over 2x TagSLAM's sigma on
    test_11 (691 of 4,500, median 14.5x, scored on the corners alone) nor test_21 (4 of 430), the
    median ratio 1.004 / 0.991 as before the widening."""
    folder = _suite_test(test)
    ratio = _sigma_ratios(folder)
    assert np.mean(np.any(ratio > 2.0, axis=1)) < 0.002, np.sum(np.any(ratio > 2.0, axis=1))
    assert np.all(np.abs(np.median(ratio, axis=0) - 1.0) < 0.015), np.median(ratio, axis=0)
