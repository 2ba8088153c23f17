"""A camera of a moving rig that sees only a moving body (issue #26 §2): its extrinsic is estimated
through the moving body the other camera poses at the same stamps (rig_init's chain through the
moving bodies, one path with static cameras); before, every one of its observations was dropped
(an error). A synthetic bag in TagSLAM's layout (tests/fixtures/tagslam_bag_fixtures)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import CONFIG, RIG_T_CAM1, T0_NS, TAGS_TS, rig_path, write_bag, write_problem
from test_tagslam_moving_bodies import _errors, _path, _seen, _wand_tags

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.transforms import rotation_angle

#: the wand only (the fixture's board as a moving body)
_WAND = (
    " - wand:\n     is_static: false\n     type: board\n     board:\n       tag_start_id: 20\n"
    "       tag_size: 0.1\n       tag_spacing: 0.5\n       tag_rows: 2\n       tag_columns: 2\n"
    "       tag_position_noise: 0.0005\n       tag_rotation_noise: 0.0005\n"
)


def _write(folder: Path, n: int) -> dict[int, np.ndarray]:
    """The fixture's room and moving rig; cam0 (extrinsic given) sees the room and the wand, cam1
    (estimated) only the wand. Returns the wand's true poses by stamp."""
    write_problem(folder, n_stamps=2)  # cameras.yaml, camera_poses.yaml
    (folder / "tag_detections.bag").unlink()
    head = CONFIG.split(" - board:")[0]
    (folder / "tagslam.yaml").write_text(head + " - rig:\n     is_static: false\n     type: simple\n" + _WAND)
    rng = np.random.default_rng(11)
    stamps = [T0_NS + i * 100_000_001 for i in range(n)]
    wand = _path(n, 0.0, (0.1, 0.0))
    messages = []
    for i, (ns, map_T_rig) in enumerate(zip(stamps, rig_path(n))):
        on_wand = {t: (wand[i] @ T, size) for t, (T, size) in _wand_tags().items()}
        messages.append((ns, 0, _seen(map_T_rig, {**TAGS_TS, **on_wand}, rng, 0.05)))
        messages.append((ns, 1, _seen(map_T_rig @ RIG_T_CAM1, on_wand, rng, 0.05)))
    assert all(dets for _, c, dets in messages if c == 1)  # cam1 sees the wand at every stamp
    assert not any(t in TAGS_TS for _, c, dets in messages if c == 1 for t, *_ in dets)
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    return dict(zip(stamps, wand))


@pytest.mark.slow
def test_camera_seeing_only_a_moving_body_is_placed_through_it(tmp_path: Path) -> None:
    folder = tmp_path / "p"
    truth = _write(folder, 12)
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    run = run_tagslam_bag(*args, folder / "tag_detections.bag", None, BagOptions(covariances=False))
    st = run.result.state
    assert all(u.all() for u in run.result.used), [int((~u).sum()) for u in run.result.used]
    assert np.linalg.norm(st.rig_T_cam[1][:3, 3] - RIG_T_CAM1[:3, 3]) < 2e-3
    assert np.degrees(rotation_angle(st.rig_T_cam[1][:3, :3], RIG_T_CAM1[:3, :3])) < 0.2
    ours = run.trajectories()["wand"]
    assert sorted(ours) == sorted(truth)
    pos, ang = _errors(ours, truth)
    assert pos < 5e-3 and ang < 0.5, (pos, ang)
