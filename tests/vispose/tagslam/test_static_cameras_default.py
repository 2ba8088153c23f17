"""Static cameras watching a moving body while a static default body lists no tags (TagSLAM's
test_24 layout: ``default_body: lab``, a moving board, a static camera rig): solved, the ids no
body lists dropped and counted (``bodies.static_default_dropped``), said in the summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import write_problem
from test_static_cameras import _run, _watched_config

from vispose.errors import VisposeError
from vispose.transforms import invert_T

LAB = """ - lab:
     is_static: true
     default_tag_size: 1.0
     type: simple
     pose:
       position: {x: 0, y: 0, z: 0}
       rotation: {x: 0, y: 0, z: 0}
       position_noise: {x: 1.0e-4, y: 1.0e-4, z: 1.0e-4}
       rotation_noise: {x: 1.0e-5, y: 1.0e-5, z: 1.0e-5}
"""


@pytest.mark.slow
def test_static_default_body_without_tags_drops_the_unlisted_ids(tmp_path: Path) -> None:
    truth = write_problem(tmp_path, n_stamps=10)
    config = "default_body: lab\n" + _watched_config(with_board=False).replace("bodies:\n", "bodies:\n" + LAB)
    (tmp_path / "tagslam.yaml").write_text(config)
    run = _run(tmp_path, None)
    summary = run.summary()
    assert (
        "default_body lab is static and lists no tags: with static cameras the ids no body lists are dropped"
        " (counted), not mapped as static tags" in summary
    )
    assert "ids no body owns" in summary and run.drops.no_body > 0
    room = run.trajectories()["room"]
    assert sorted(room) == truth["stamps"]
    for ns, map_T_rig in truth["map_T_rig"].items():
        assert np.linalg.norm(room[ns][:3, 3] - invert_T(map_T_rig)[:3, 3]) < 0.01
    # a static default body that lists tags keeps its role: the ids no body lists join it (here
    # tag 3 moves with the room in the bag, so every stamp contradicts it: max_subgraph_error
    # throws each one away, an error naming the count, unless the limit is lifted)
    listed = config.replace(LAB, LAB + "     tags:\n       - id: 3\n         size: 0.2\n")
    (tmp_path / "tagslam.yaml").write_text(listed)
    with pytest.raises(VisposeError, match=r"every stamp with tags \(10\) was thrown away above max_subgraph_error"):
        _run(tmp_path, None)
    lifted = listed.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  max_subgraph_error: 1.0e12\n")
    assert lifted != listed
    (tmp_path / "tagslam.yaml").write_text(lifted)
    kept = _run(tmp_path, None)
    assert "default_body lab is static and lists no tags" not in kept.summary()
    assert kept.drops.no_body < run.drops.no_body
