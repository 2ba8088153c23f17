"""Static cameras (issue #26 §2): a static rig body (``is_static: true``) is one pose for every
stamp, each moving body it watches posed per stamp it is seen (``RigProblem.static_rig``): several
moving bodies and static tags at once; one moving body (TagSLAM's test_4 wand, test_15 cube) the
same answer as the problem read the other way round (the cameras moving, the body static: the role
swap that solved this case before). Synthetic bags in TagSLAM's layout."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import yaml
from tagslam_bag_fixtures import (
    CONFIG,
    RIG_T_CAM1,
    T0_NS,
    TAGS_TS,
    camera_yaml,
    pose_yaml,
    rig_path,
    write_bag,
    write_problem,
)
from test_tagslam_moving_bodies import _MOVERS, CUBE_T_31, _errors, _path, _seen, _wand_tags

from vispose.errors import VisposeError
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tum import load_tum
from vispose.transforms import invert_T, make_T, matrix_to_rotvec, rotation_angle, rotvec_to_matrix

#: the cameras' body, static; with ``pose``: a prior at the true place of the cameras
_STATIC_RIG = " - rig:\n     is_static: true\n     type: simple\n"


def _watched_config(with_board: bool) -> str:
    """The fixture's scene read the other way round: the rig static (its pose prior at the
    identity), the room moving (by the inverse of the rig's path) with its tags; the board (static
    in the config, moving with the room in the bag) only ``with_board``."""
    head, board = CONFIG.split(" - board:")
    board = " - board:" + board.split(" - rig:")[0]
    head = head.replace("default_body: room\n", "").replace(
        " - room:\n     is_static: true", " - room:\n     is_static: false"
    )
    head = head.split("     pose:\n", 1)[0] + "     type: simple\n     tags:" + head.split("     tags:", 1)[1]
    return head + (board if with_board else "") + _STATIC_RIG + pose_yaml(5, "1.0e-6", "1.0e-6")


def _run(folder: Path, out: Path | None):
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    return run_tagslam_bag(*args, folder / "tag_detections.bag", out, BagOptions(covariances=False))


#: the static cameras' body: at the rig path's first pose, 1.6 m above the room's tags, looking down
_MAP_T_RIG = rig_path(8)[0]


def _pose_prior_yaml(T: np.ndarray) -> str:
    """A body's tight ``pose:`` block at ``T``."""
    rv, p = matrix_to_rotvec(T[:3, :3]).tolist(), T[:3, 3].tolist()
    return (
        pose_yaml(5, "1.0e-6", "1.0e-6")
        .replace("position: {x: 0, y: 0, z: 0}", f"position: {{x: {p[0]!r}, y: {p[1]!r}, z: {p[2]!r}}}")
        .replace("rotation: {x: 0, y: 0, z: 0}", f"rotation: {{x: {rv[0]!r}, y: {rv[1]!r}, z: {rv[2]!r}}}")
    )


def _write(folder: Path, n: int, rig_prior: bool) -> dict[str, dict[int, np.ndarray]]:
    """The fixture's room (tag 0 known, 1-3 estimated) and cameras, the cameras held still at the
    rig path's first pose, the wand (board) and the cube moving between them and the room."""
    write_problem(folder, n_stamps=2)  # cameras.yaml, camera_poses.yaml
    (folder / "tag_detections.bag").unlink()
    map_T_rig = _MAP_T_RIG
    rig = _STATIC_RIG + (_pose_prior_yaml(map_T_rig) if rig_prior else "")
    head = CONFIG.split(" - board:")[0]
    (folder / "tagslam.yaml").write_text(head + rig + _MOVERS)
    rng = np.random.default_rng(5)
    stamps = [T0_NS + i * 100_000_001 for i in range(n)]
    wand, cube = _path(n, 0.0, (0.25, 0.1)), _path(n, 2.0, (0.75, -0.1))
    messages = []
    for i, ns in enumerate(stamps):
        tags = dict(TAGS_TS)
        tags.update({t: (wand[i] @ T, size) for t, (T, size) in _wand_tags().items()})
        tags.update({30: (cube[i], 0.1), 31: (cube[i] @ CUBE_T_31, 0.1)})
        if i % 5 == 4:  # the cube out of sight at every fifth stamp
            tags.pop(30), tags.pop(31)
        for c in (0, 1):
            messages.append((ns, c, _seen(map_T_rig @ (RIG_T_CAM1 if c == 1 else np.eye(4)), tags, rng, 0.05)))
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    hidden = {ns for i, ns in enumerate(stamps) if i % 5 == 4}
    return {
        "rig": {0: map_T_rig},
        "wand": dict(zip(stamps, wand)),
        "cube": {ns: T for ns, T in zip(stamps, cube) if ns not in hidden},
    }


@pytest.mark.slow
@pytest.mark.parametrize("rig_prior", [False, True])
def test_static_cameras_watching_two_moving_bodies_and_static_tags(tmp_path: Path, rig_prior: bool) -> None:
    """Two static cameras see the room's tags (static, tag 0 known) and two moving bodies: the
    cameras' body gets one pose (from the room's tags, or its pose prior), the wand and the cube
    a pose per stamp they are seen, each its trajectory_<body>.tum, mm-level."""
    folder = tmp_path / "p"
    truth = _write(folder, 12, rig_prior)
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    run = run_tagslam_bag(*args, folder / "tag_detections.bag", tmp_path / "out", BagOptions())
    summary = run.summary()
    assert summary.startswith("bodies: wand (moving), cube (moving), static: room, rig (2 static camera(s))"), summary
    where = "its pose prior" if rig_prior else "no pose prior: placed by the static tags of known pose"
    assert f"static cameras: 2 on rig, one pose for every stamp ({where}; its 12 stamps' poses within " in summary
    spread = re.search(r"stamps' poses within ([0-9.]+) mm", summary)
    assert spread is not None and float(spread.group(1)) < 0.01, summary
    assert "moving body cube: posed at 10 of 12 stamps, 2 not posed: none of its tags seen" in summary
    assert not (tmp_path / "out" / "trajectory_rig.tum").exists()  # the cameras do not move
    st = run.result.state
    rig_poses = list(st.map_T_rig.values())
    assert len(rig_poses) == 12
    assert max(np.linalg.norm(T[:3, 3] - rig_poses[0][:3, 3]) for T in rig_poses) < 1e-5  # one pose (ties at 0.1 mm)
    map_T_rig = rig_poses[0]
    rig_err = np.linalg.norm(map_T_rig[:3, 3] - truth["rig"][0][:3, 3])
    assert rig_err < (1e-5 if rig_prior else 3e-3), rig_err
    assert np.linalg.norm(st.rig_T_cam[1][:3, 3] - RIG_T_CAM1[:3, 3]) < 1e-3  # cam1's extrinsic, estimated
    for body in ("wand", "cube"):
        ours = load_tum(tmp_path / "out" / f"trajectory_{body}.tum")
        assert sorted(ours) == sorted(truth[body]), body
        # seen from the cameras: the solve's own accuracy
        rel = {s: invert_T(map_T_rig) @ T for s, T in ours.items()}
        rel_truth = {s: invert_T(truth["rig"][0]) @ T for s, T in truth[body].items()}
        pos, ang = _errors(rel, rel_truth)
        assert pos < 1e-3 and ang < 0.5, (body, pos, ang)
        pos, ang = _errors(ours, truth[body])  # in the map: within the cameras' own error there
        assert pos < rig_err + 1e-3 and ang < 0.5, (body, pos, ang, rig_err)
    # the room's estimated tags stay static in the map, the cube's tag 31 is placed on the cube
    seen = {int(t) for o in run.problem.obs for t in o.tag}
    assert seen & set(TAGS_TS) == set(st.map_T_tag) and len(st.map_T_tag) >= 3
    assert "tags not connected to the map" not in summary
    assert np.linalg.norm(st.body_T_tag[31][:3, 3] - CUBE_T_31[:3, 3]) < 2e-3
    # every moving pose has its covariance (body frame, rotation first; at the config's 1 px, so
    # scaled to the 0.05 px of the corners): the true error within 3 sigma everywhere
    assert len(run.result.moving_cov) == 12 + 10
    stamps = [int(ns) for ns in run.stamps_ns]
    for (k, s), cov in run.result.moving_cov.items():
        err = np.linalg.norm(st.map_T_moving[(k, s)][:3, 3] - truth[run.problem.moving[k]][stamps[s]][:3, 3])
        sigma = 0.05 * np.sqrt(np.trace(cov[3:, 3:]))
        assert 0 < sigma and err < 3 * sigma, (k, s, err, sigma)
    # poses.yaml carries the cameras' body with its solved pose, the moving bodies' tags
    bodies = {
        k: v for b in yaml.safe_load((tmp_path / "out" / "poses.yaml").read_text())["bodies"] for k, v in b.items()
    }
    position = bodies["rig"]["pose"]["position"]
    assert np.allclose([position[a] for a in "xyz"], map_T_rig[:3, 3], atol=1e-6)
    assert bodies["rig"]["is_static"] and not bodies["wand"]["is_static"] and len(bodies["wand"]["tags"]) == 4


@pytest.mark.slow
def test_static_cameras_watching_one_moving_body(tmp_path: Path) -> None:
    """One moving body (the room) before static cameras with a pose prior: the same answer, to
    1e-5, as the problem read the other way round (the room static, the rig moving; inverted)."""
    truth = write_problem(tmp_path / "p", n_stamps=12)
    (tmp_path / "p" / "tagslam.yaml").write_text(_watched_config(with_board=False))
    run = _run(tmp_path / "p", tmp_path / "out")
    summary = run.summary()
    assert summary.startswith("bodies: room (moving), static: rig (2 static camera(s))"), summary
    assert "static cameras: 2 on rig, one pose for every stamp (its pose prior; its 12 stamps' poses" in summary
    assert "ids no body owns" in summary  # the board's tags: no body, counted
    ours = load_tum(tmp_path / "out" / "trajectory_room.tum")
    assert sorted(ours) == truth["stamps"]
    head = CONFIG.split(" - board:")[0].replace("default_body: room\n", "")
    (tmp_path / "p" / "tagslam.yaml").write_text(head + " - rig:\n     is_static: false\n     type: simple\n")
    plain = _run(tmp_path / "p", tmp_path / "plain").trajectories()["rig"]
    for s, map_T_rig in truth["map_T_rig"].items():
        want = invert_T(map_T_rig)  # the room moves by the inverse of the rig's path
        assert np.linalg.norm(ours[s][:3, 3] - want[:3, 3]) < 0.01
        assert np.degrees(rotation_angle(ours[s][:3, :3], want[:3, :3])) < 1.5  # 12 stamps, 4 tags, one known
        same = invert_T(plain[s])
        assert np.linalg.norm(ours[s][:3, 3] - same[:3, 3]) < 1e-5
        assert rotation_angle(ours[s][:3, :3], same[:3, :3]) < 1e-5


def test_odometry_of_the_watched_body_is_fused(tmp_path: Path) -> None:
    """The watched body's odom_topic links its own poses (tests/vispose/tagslam/test_moving_odometry.py),
    so a topic the bag lacks is an error naming it, not dropped in silence."""
    write_problem(tmp_path / "p", n_stamps=4)
    odom = "     odom_topic: /room/odom\n     odom_translation_noise: 0.01\n     odom_rotation_noise: 0.01\n"
    config = _watched_config(with_board=False).replace(
        " - room:\n     is_static: false\n", " - room:\n     is_static: false\n" + odom
    )
    assert "/room/odom" in config
    (tmp_path / "p" / "tagslam.yaml").write_text(config)
    with pytest.raises(VisposeError, match="no nav_msgs/Odometry messages on /room/odom"):
        _run(tmp_path / "p", None)


@pytest.mark.slow
def test_amnesia_carries_a_static_camera_body_without_a_pose_prior(tmp_path: Path) -> None:
    """Under amnesia every stamp is solved on its own; the cameras' body without a pose prior is
    carried from stamp to stamp at TagSLAM's 1 mm / 1 mrad bolt (copyPosesAndReset carries every
    body but a static one with a pose prior): its stamps' poses stay together (25 mm apart
    without the carry on this scene), the moving bodies within 10 mm of the truth."""
    folder = tmp_path / "p"
    truth = _write(folder, 12, rig_prior=False)
    (folder / "tagslam.yaml").write_text("amnesia: true\n" + (folder / "tagslam.yaml").read_text())
    run = _run(folder, None)
    summary = run.summary()
    assert "amnesia: carried from each stamp to the next at TagSLAM's 1 mm / 1 mrad bolt" in summary
    rig_poses = list(run.result.state.map_T_rig.values())
    assert len(rig_poses) == 12
    assert max(np.linalg.norm(T[:3, 3] - rig_poses[0][:3, 3]) for T in rig_poses) < 1e-3
    for body in ("wand", "cube"):
        pos, ang = _errors(run.trajectories()[body], truth[body])
        assert pos < 0.01 and ang < 1.0, (body, pos, ang)


_RIG_T_CAM2 = make_T(rotvec_to_matrix([0.0, -0.25, 0.0]), [-0.12, 0.0, 0.0])


@pytest.mark.slow
def test_estimated_cameras_placed_through_the_moving_body_in_a_chain(tmp_path: Path) -> None:
    """Three static cameras watching only the wand, only cam0's extrinsic given; cam2 never sees
    the wand at a stamp cam0 sees it, cam1 at both: cam1 is placed through the wand cam0 poses,
    then cam2 through the wand cam1 poses (rig_init.moving_extrinsics, repeated), and the wand is
    posed at every stamp, mm-level."""
    folder = tmp_path / "p"
    write_problem(folder, n_stamps=2)
    (folder / "tag_detections.bag").unlink()
    (folder / "cameras.yaml").write_text(camera_yaml("cam0") + camera_yaml("cam1") + camera_yaml("cam2"))
    head = CONFIG.split(" - room:")[0].replace("default_body: room\n", "")
    (folder / "tagslam.yaml").write_text(
        head + _STATIC_RIG + _pose_prior_yaml(_MAP_T_RIG) + _MOVERS.split(" - cube:")[0]
    )
    rng = np.random.default_rng(7)
    n = 12
    stamps = [T0_NS + i * 100_000_001 for i in range(n)]
    wand = _path(n, 0.0, (0.25, 0.1))
    seen_by = {0: range(0, 6), 1: range(3, 12), 2: range(8, 12)}
    rig_T_cam = {0: np.eye(4), 1: RIG_T_CAM1, 2: _RIG_T_CAM2}
    messages = []
    for i, ns in enumerate(stamps):
        tags = {t: (wand[i] @ T, size) for t, (T, size) in _wand_tags().items()}
        for c in (0, 1, 2):
            messages.append((ns, c, _seen(_MAP_T_RIG @ rig_T_cam[c], tags, rng, 0.05) if i in seen_by[c] else []))
    assert all(dets for ns, c, dets in messages if stamps.index(ns) in seen_by[c])  # each sees the wand whole
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    run = _run(folder, None)
    st = run.result.state
    for c in (1, 2):
        assert np.linalg.norm(st.rig_T_cam[c][:3, 3] - rig_T_cam[c][:3, 3]) < 3e-3, c
        assert np.degrees(rotation_angle(st.rig_T_cam[c][:3, :3], rig_T_cam[c][:3, :3])) < 0.1, c
    ours = run.trajectories()["wand"]
    assert sorted(ours) == stamps
    pos, ang = _errors(ours, dict(zip(stamps, wand)))
    assert pos < 1e-3 and ang < 0.2, (pos, ang)
