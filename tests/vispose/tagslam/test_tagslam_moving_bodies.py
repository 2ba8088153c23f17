"""Several moving bodies per stamp (issue #26 §2): a moving two-camera rig among static tags
watching two other moving bodies, a board (``wand``) and a simple body with one tag of known
place and one estimated (``cube``); each gets a pose per stamp it is seen and its
``trajectory_<body>.tum``. A synthetic bag in TagSLAM's layout (tests/fixtures/tagslam_bag_fixtures)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import (
    CONFIG,
    RIG_T_CAM1,
    T0_NS,
    TAGS_TS,
    board_yaml,
    pose_yaml,
    rig_path,
    tag_detections,
    write_bag,
    write_problem,
)

from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tum import load_tum
from vispose.transforms import invert_T, make_T, rotation_angle, rotvec_to_matrix

_MOVERS = (
    board_yaml("wand", False, 20)
    + " - cube:\n     is_static: false\n     type: simple\n     tags:\n       - id: 30\n         size: 0.1\n"
    + pose_yaml(9, "1.0e-4", "1.0e-4")
    + "       - id: 31\n         size: 0.1\n"
)
CUBE_T_31 = make_T(rotvec_to_matrix([0.0, 0.3, 0.0]), [0.18, 0.02, -0.03])  # estimated by the solve


def _wand_tags() -> dict[int, tuple[np.ndarray, float]]:
    step = 0.1 * 1.5
    return {20 + 2 * r + c: (make_T(np.eye(3), [c * step, r * step, 0.0]), 0.1) for r in range(2) for c in range(2)}


def _path(n: int, phase: float, centre: tuple[float, float]) -> list[np.ndarray]:
    """map_T_body: between the rig (z ~ 1.6) and the room's tags (z = 0), facing the rig."""
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n + phase
        pos = [centre[0] + 0.15 * np.cos(a), centre[1] + 0.1 * np.sin(a), 0.7 + 0.05 * np.sin(2 * a)]
        out.append(make_T(rotvec_to_matrix([0.15 * np.sin(a), 0.1 * np.cos(a), 0.3 * a]), pos))
    return out


def _seen(map_T_cam: np.ndarray, tags: dict[int, tuple[np.ndarray, float]], rng: np.random.Generator, noise: float):
    return tag_detections(map_T_cam, tags, rng, noise, facing=True)


def _write(folder: Path, n: int, noise: float = 0.05) -> dict[str, dict[int, np.ndarray]]:
    """The fixture's room, rig and cameras (its board left out) plus the two moving bodies."""
    write_problem(folder, n_stamps=2)  # cameras.yaml, camera_poses.yaml
    (folder / "tag_detections.bag").unlink()
    head = CONFIG.split(" - board:")[0]
    (folder / "tagslam.yaml").write_text(head + " - rig:\n     is_static: false\n     type: simple\n" + _MOVERS)
    rng = np.random.default_rng(3)
    stamps = [T0_NS + i * 100_000_001 for i in range(n)]
    wand, cube = _path(n, 0.0, (-0.25, 0.1)), _path(n, 2.0, (0.25, -0.1))
    messages = []
    for i, (ns, map_T_rig) in enumerate(zip(stamps, rig_path(n))):
        tags = dict(TAGS_TS)
        tags.update({t: (wand[i] @ T, size) for t, (T, size) in _wand_tags().items()})
        tags.update({30: (cube[i], 0.1), 31: (cube[i] @ CUBE_T_31, 0.1)})
        if i % 5 == 4:  # the cube out of sight at every fifth stamp
            tags.pop(30), tags.pop(31)
        for c in (0, 1):
            map_T_cam = map_T_rig @ (RIG_T_CAM1 if c == 1 else np.eye(4))
            messages.append((ns, c, _seen(map_T_cam, tags, rng, noise)))
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    hidden = {ns for i, ns in enumerate(stamps) if i % 5 == 4}
    return {
        "wand": dict(zip(stamps, wand)),
        "cube": {ns: T for ns, T in zip(stamps, cube) if ns not in hidden},
    }


def _errors(ours: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> tuple[float, float]:
    pos = [np.linalg.norm(ours[s][:3, 3] - T[:3, 3]) for s, T in truth.items()]
    ang = [np.degrees(rotation_angle(ours[s][:3, :3], T[:3, :3])) for s, T in truth.items()]
    return float(np.median(pos)), float(np.median(ang))


@pytest.mark.slow
def test_two_moving_bodies_beside_a_moving_rig(tmp_path: Path) -> None:
    truth = _write(tmp_path / "p", 15)
    folder = tmp_path / "p"
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    run = run_tagslam_bag(*args, folder / "tag_detections.bag", tmp_path / "out", BagOptions())
    summary = run.summary()
    assert summary.startswith("bodies: rig (moving, 2 camera(s)), wand (moving), cube (moving), static: room")
    assert "moving body cube: posed at 12 of 15 stamps, 3 not posed: none of its tags seen" in summary
    rig = load_tum(tmp_path / "out" / "trajectory_rig.tum")
    rig_truth = dict(zip(sorted(truth["wand"]), rig_path(15)))
    rig_pos, rig_ang = _errors(rig, rig_truth)  # the map itself turns about the one anchored tag
    for body in ("wand", "cube"):
        ours = load_tum(tmp_path / "out" / f"trajectory_{body}.tum")
        assert sorted(ours) == sorted(truth[body]), body
        # seen from the rig: the solve's own accuracy (the chain rig -> camera -> tag -> body)
        rel = {s: invert_T(rig[s]) @ ours[s] for s in ours}
        rel_truth = {s: invert_T(rig_truth[s]) @ T for s, T in truth[body].items()}
        pos, ang = _errors(rel, rel_truth)
        assert pos < 1e-3 and ang < 0.5, (body, pos, ang)
        pos, ang = _errors(ours, truth[body])  # in the map: no worse than the rig's own error there
        assert pos < rig_pos + 1e-3 and ang < rig_ang + 0.3, (body, pos, ang, rig_pos, rig_ang)
    # tag 31's place on the cube, estimated in the cube's frame (ours: the AprilTag frame)
    body_T_31 = run.result.state.body_T_tag[31]
    assert np.linalg.norm(body_T_31[:3, 3] - CUBE_T_31[:3, 3]) < 2e-3
    # every pose of a moving body has its covariance (body frame, rotation first; at the config's
    # 1 px, so scaled to the 0.05 px of the corners): the true error within 3 sigma everywhere
    assert len(run.result.moving_cov) == 15 + 12
    st, stamps = run.result.state, [int(ns) for ns in run.stamps_ns]
    for (k, s), cov in run.result.moving_cov.items():
        map_T_body, want = st.map_T_moving[(k, s)], truth[run.problem.moving[k]][stamps[s]]
        err = np.linalg.norm(map_T_body[:3, 3] - want[:3, 3])
        sigma = 0.05 * np.sqrt(np.trace(cov[3:, 3:]))
        assert 0 < sigma and err < 3 * sigma, (k, s, err, sigma)


@pytest.mark.slow
def test_fake_odometry_of_a_moving_body_links_its_stamps(tmp_path: Path) -> None:
    """A moving body's fake_odom_*_noise links every two consecutive stamps: held tight, the
    cube's poses all but coincide, and it is posed at the two stamps it is hidden at too (as
    TagSLAM poses it); the rig and the wand (TagSLAM's 1 m / 1 rad links, its switch being
    global) keep moving."""
    folder = tmp_path / "p"
    _write(folder, 10)
    text = (folder / "tagslam.yaml").read_text()
    tight = "     type: simple\n     fake_odom_translation_noise: 1.0e-6\n     fake_odom_rotation_noise: 1.0e-6\n"
    (folder / "tagslam.yaml").write_text(
        text.replace(
            " - cube:\n     is_static: false\n     type: simple\n", " - cube:\n     is_static: false\n" + tight
        )
    )
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    run = run_tagslam_bag(*args, folder / "tag_detections.bag", None, BagOptions(covariances=False))
    cube = list(run.trajectories()["cube"].values())
    wand = list(run.trajectories()["wand"].values())
    assert len(cube) == 10
    summary = run.summary()
    assert (
        "moving body cube: posed at 10 of 10 stamps (2 through its odometry or fake odometry alone, none of its tags seen)"
        in summary
    )
    assert "fake odometry of moving body wand: 9 identity links between consecutive stamps (noise 1 m, 1 rad" in summary
    assert max(np.linalg.norm(T[:3, 3] - cube[0][:3, 3]) for T in cube) < 1e-3
    assert max(np.linalg.norm(T[:3, 3] - wand[0][:3, 3]) for T in wand) > 0.1


def test_indeterminate_moving_body_pose_leaves_that_stamp_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """GTSAM naming a moving body's pose at one stamp indeterminate (``d``, ``r`` or ``v`` key):
    that pose leaves the graph, said so, and the rest is solved again."""
    import gtsam

    from vispose.tagslam import rig_graph
    from vispose.tagslam.newton import indeterminate
    from vispose.tagslam.problem import NCAM, NMOV

    for sym, idx in (("d", NMOV * 2 + 1), ("r", NMOV * 2 + 1), ("v", NCAM * (NMOV * 2 + 1) + 1)):
        msg = f"Indeterminant linear system detected while working near variable 1 (Symbol: {sym}{idx})."
        assert indeterminate(RuntimeError(msg)) == ("moving", NMOV * 2 + 1)
    folder = tmp_path / "p"
    _write(folder, 6)
    real = rig_graph.optimize
    calls = []

    def once(graph, values, *args):
        calls.append(1)
        if len(calls) == 1:
            key = gtsam.Symbol("d", NMOV * 2 + 1)
            raise RuntimeError(f"Indeterminant linear system ... (Symbol: {key.string()}).")
        return real(graph, values, *args)

    monkeypatch.setattr(rig_graph, "optimize", once)
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    run = run_tagslam_bag(*args, folder / "tag_detections.bag", None, BagOptions(covariances=False))
    stamps = [int(ns) for ns in run.stamps_ns]
    assert stamps[2] not in run.trajectories()["cube"] and len(run.trajectories()["cube"]) == 4  # stamp 4 hidden
    assert "unconstrained (removed): cube at stamp 2" in run.summary()
    assert "at a stamp where that body has no pose" in run.summary()  # its observations there, counted
    assert len(run.trajectories()["wand"]) == 6
