"""Found by bench/tagslam_sweep.py (``amnesia: true`` on TagSLAM's test_1, 2 and 8): with amnesia
a stamp that sees only one tag without a pose prior is solved on its own, GTSAM calls that tag
indeterminate and it leaves the graph; the stamp must leave with it (counted, not posed at its
initial value by no factor), and the empty graph must not reach the covariances (it was an
internal error, ``zero-size array to reduction operation maximum``)."""

from __future__ import annotations

from pathlib import Path

from tagslam_bag_fixtures import CONFIG, T0_NS, write_bag, write_problem

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag

AMNESIC = CONFIG.replace("default_body: room\n", "default_body: room\namnesia: true\n")


def test_amnesia_stamp_seeing_one_free_tag_is_not_posed(tmp_path: Path) -> None:
    truth = write_problem(tmp_path, n_stamps=6)
    messages = list(truth["messages"])
    last = truth["stamps"][-1]
    lone = T0_NS + 6 * 100_000_001  # one more stamp: cam0 sees free tag 1 alone, cam1 nothing
    cam0 = next(d for ns, c, d in messages if ns == last and c == 0)
    free = [d for d in cam0 if d[0] == 1]
    assert free, "the fixture's cam0 sees tag 1 at the last stamp"
    messages += [(lone, 0, free), (lone, 1, [])]
    (tmp_path / "tag_detections.bag").unlink()
    write_bag(tmp_path / "tag_detections.bag", "ros1", messages)
    (tmp_path / "tagslam.yaml").write_text(AMNESIC)
    run = run_tagslam_bag(
        tmp_path / "tagslam.yaml",
        tmp_path / "cameras.yaml",
        tmp_path / "camera_poses.yaml",
        tmp_path / "tag_detections.bag",
        None,
        BagOptions(covariances=True),
    )
    assert 6 not in run.map_T_rig and len(run.map_T_rig) == 6
    assert "stamp 6" in run.result.unconstrained
    assert "stamps with tags but no pose: 1" in run.summary()
