"""bench/tagslam_sweep.py's variants are data edits of a test's own files: each case changes a copy
(the shared files and the loaded originals stay as they were) and says whether it applies."""

from __future__ import annotations

import copy
import sys
from pathlib import Path

import pytest
from paths import REALDATA

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "bench"))

import tagslam_sweep as sweep

SUITE = REALDATA / "tagslam_test"


@pytest.mark.skipif(not (SUITE / "test_13").is_dir(), reason="TagSLAM regression data (shared/realdata) absent")
def test_cases_edit_copies_and_say_where_they_apply() -> None:
    d = SUITE / "test_13"
    texts = {p.name: p.read_text() for p in d.glob("*.yaml")}
    base = sweep.load_inputs(d)
    base.most_seen_tag = 74  # on board_72 (ids 72-77)
    kept = copy.deepcopy(base)
    applied = {}
    for name, (change, expect) in sweep.CASES.items():
        x = copy.deepcopy(base)
        applied[name] = change(x)
        assert expect in ("same", "info")
        if applied[name]:
            assert (x.config, x.cameras, x.poses, x.args) != (base.config, base.cameras, base.poses, base.args), name
    assert (base.config, base.cameras, base.poses) == (kept.config, kept.cameras, kept.poses)
    assert {p.name: p.read_text() for p in d.glob("*.yaml")} == texts
    # test_13: one camera, no odometry, no default body listing tags; a board owns the most-seen tag
    assert not applied["camera_subset"] and not applied["odom_fixed_noise"] and applied["no_body_pose"]
    x = copy.deepcopy(base)
    sweep.ignore_most_seen(x)
    owner = [n for n, b in sweep.bodies_of(x.config) if 74 in (b.get("ignore_tags") or [])]
    assert owner == ["board_72"]
