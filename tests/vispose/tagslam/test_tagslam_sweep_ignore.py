"""Found by bench/tagslam_sweep.py (TagSLAM's test_11 lists ids in its default body's ignore_tags):
a detection of an ignored id is counted as ignored, not as an id no body owns '(no default_body)'
while the config has one."""

from __future__ import annotations

from pathlib import Path

from tagslam_bag_fixtures import CONFIG, write_problem

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag

ROOM = " - room:\n     is_static: true\n"


def _run(folder: Path, config: str):
    (folder / "tagslam.yaml").write_text(config)
    return run_tagslam_bag(
        folder / "tagslam.yaml",
        folder / "cameras.yaml",
        folder / "camera_poses.yaml",
        folder / "tag_detections.bag",
        None,
        BagOptions(covariances=False),
    )


def test_ignored_ids_are_counted_as_ignored(tmp_path: Path) -> None:
    write_problem(tmp_path, n_stamps=6)
    assert ROOM in CONFIG
    plain = _run(tmp_path, CONFIG)
    assert plain.drops.ignored == 0 and plain.drops.no_body == 0
    ignored = _run(tmp_path, CONFIG.replace(ROOM, ROOM + "     ignore_tags: [2, 0]\n"))
    seen = sum(int((o.tag == 2).sum()) + int((o.tag == 0).sum()) for o in plain.problem.obs)
    assert seen > 0 and ignored.drops.ignored == seen and ignored.drops.no_body == 0
    assert f"{seen} ids in a body's ignore_tags" in ignored.summary()
    assert "no default_body" not in ignored.summary()
    # without a default body the unlisted id 2 is owned by none: counted so
    bare = CONFIG.replace("default_body: room\n", "")
    none = _run(tmp_path, bare.replace(ROOM, ROOM + "     ignore_tags: [2, 0]\n"))
    assert none.drops.no_body > 0 and 0 < none.drops.ignored < seen
