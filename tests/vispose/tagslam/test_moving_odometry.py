"""The odometry of a moving body other than the rig (issue #26 §2): a moving two-camera rig among
the room's static tags watches a board (``wand``) seen at only 3 of 12 stamps; the wand's own
nav_msgs/Odometry (its ``T_body_odom``) poses it at the other 9, in a batch and with ``amnesia``.
A synthetic bag in TagSLAM's layout (tests/fixtures/tagslam_bag_fixtures)."""

from __future__ import annotations

from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest
from tagslam_bag_fixtures import (
    CONFIG,
    RIG_T_CAM1,
    T0_NS,
    TAGS_TS,
    board_yaml,
    rig_path,
    tag_detections,
    write_bag,
    write_problem,
)

from vispose.tagslam.rig_api import BagOptions, BagRunResult, run_tagslam_bag
from vispose.tagslam.tum import load_tum
from vispose.transforms import invert_T, make_T, matrix_to_rotvec, rotation_angle, rotvec_to_matrix

N = 12
SEEN = (0, 1, 11)  # the stamps the wand is in view at
BODY_T_IMU = make_T(rotvec_to_matrix([0.2, 2.5, -0.1]), [0.05, 0.01, -0.03])
ODOM_T_MAP = make_T(rotvec_to_matrix([0.0, 0.0, -0.7]), [2.0, 3.0, -0.5])  # the odometry's own world


def _xyz(v: np.ndarray) -> str:
    return "{" + ", ".join(f"{a}: {float(x)!r}" for a, x in zip("xyz", v)) + "}"


def _wand_block(odometry: bool, fake: bool = False) -> str:
    """The ``bodies:`` entry of the wand, a moving 2x2 board, with its odometry (or its fake
    odometry) where asked."""
    odom = (
        '     odom_topic: "/wand/odom"\n     odom_translation_noise: 0.001\n     odom_rotation_noise: 0.001\n'
        f"     T_body_odom:\n       position: {_xyz(BODY_T_IMU[:3, 3])}\n"
        f"       rotation: {_xyz(matrix_to_rotvec(BODY_T_IMU[:3, :3]))}\n"
    )
    if fake:
        odom = "     fake_odom_translation_noise: 1.0\n     fake_odom_rotation_noise: 1.0\n"
    extra = odom if odometry or fake else ""
    return board_yaml("wand", False, 20).replace("     type: board\n", extra + "     type: board\n")


def _wand_config(odometry: bool, amnesia: bool, fake: bool = False) -> str:
    """The fixture's room (its board left out) and moving rig, with the wand."""
    head = CONFIG.split(" - board:")[0]
    rig = " - rig:\n     is_static: false\n     type: simple\n"
    return ("amnesia: true\n" if amnesia else "") + head + rig + _wand_block(odometry, fake)


def _static_config() -> str:
    """Static cameras (the rig body ``rig``, no pose: the map is its frame) watching the wand alone."""
    head = CONFIG.split("default_body:")[0]
    return head + "bodies:\n - rig:\n     is_static: true\n     type: simple\n" + _wand_block(True)


def _wand_path(n: int) -> list[np.ndarray]:
    """map_T_wand: between the rig (z ~ 1.6) and the room's tags (z = 0), facing the rig."""
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        pos = [-0.2 + 0.15 * np.cos(a), 0.1 * np.sin(a), 0.7 + 0.05 * np.sin(2 * a)]
        out.append(make_T(rotvec_to_matrix([0.15 * np.sin(a), 0.1 * np.cos(a), 0.3 * a]), pos))
    return out


def _seen(map_T_cam: np.ndarray, tags: dict[int, tuple[np.ndarray, float]], rng: np.random.Generator) -> list:
    return tag_detections(map_T_cam, tags, rng, 0.05, facing=True)


def _write(folder: Path, odometry: bool = True, amnesia: bool = False, static: bool = False) -> dict[int, np.ndarray]:
    """The scene's four files in ``folder`` (``static``: cameras held still at the rig's first
    pose, watching the wand alone); returns the wand's true poses by stamp (ns)."""
    write_problem(folder, n_stamps=2)  # cameras.yaml, camera_poses.yaml
    (folder / "tag_detections.bag").unlink()
    (folder / "tagslam.yaml").write_text(_static_config() if static else _wand_config(odometry, amnesia))
    rng = np.random.default_rng(5)
    stamps = [T0_NS + i * 100_000_001 for i in range(N)]
    wand = _wand_path(N)
    step = 0.1 * 1.5
    board = {20 + 2 * r + c: make_T(np.eye(3), [c * step, r * step, 0.0]) for r in range(2) for c in range(2)}
    messages = []
    rigs = [rig_path(N)[0]] * N if static else rig_path(N)
    for i, (ns, map_T_rig) in enumerate(zip(stamps, rigs)):
        tags = {} if static else dict(TAGS_TS)
        if i in SEEN:
            tags.update({t: (wand[i] @ T, 0.1) for t, T in board.items()})
        for c in (0, 1):
            messages.append((ns, c, _seen(map_T_rig @ (RIG_T_CAM1 if c == 1 else np.eye(4)), tags, rng)))
    odom = [(ns, ODOM_T_MAP @ T @ BODY_T_IMU) for ns, T in zip(stamps, wand)]
    write_bag(folder / "tag_detections.bag", "ros1", messages, odometry=odom, odometry_topic="/wand/odom")
    return dict(zip(stamps, wand))


def _run(folder: Path, out: Path | None = None) -> BagRunResult:
    args = (folder / "tagslam.yaml", folder / "cameras.yaml", folder / "camera_poses.yaml")
    return run_tagslam_bag(*args, folder / "tag_detections.bag", out, BagOptions(covariances=False))


def _errors_mm_deg(ours: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> tuple[float, float]:
    pos = max(1e3 * np.linalg.norm(ours[s][:3, 3] - T[:3, 3]) for s, T in truth.items())
    ang = max(np.degrees(rotation_angle(ours[s][:3, :3], T[:3, :3])) for s, T in truth.items())
    return float(pos), float(ang)


@pytest.mark.slow
def test_odometry_poses_a_moving_body_where_it_is_not_seen(tmp_path: Path) -> None:
    truth = _write(tmp_path / "p")
    run = _run(tmp_path / "p", tmp_path / "out")
    summary = run.summary()
    assert "odometry of moving body wand: 12 messages on /wand/odom, 12 at a stamp of the solve (0 at none" in summary
    assert ", 11 relative pose factors" in summary
    assert (
        "moving body wand: posed at 12 of 12 stamps (9 through its odometry or fake odometry alone, none of its tags seen)"
        in summary
    )
    ours = load_tum(tmp_path / "out" / "trajectory_wand.tum")
    assert sorted(ours) == sorted(truth)
    unseen = {ns: T for i, (ns, T) in enumerate(sorted(truth.items())) if i not in SEEN}
    pos, ang = _errors_mm_deg(ours, unseen)
    assert pos < 1.0 and ang < 0.1, (pos, ang)  # measured 0.54 mm, 0.09 deg: the seen stamps' accuracy
    pos, ang = _errors_mm_deg(ours, truth)
    assert pos < 1.0 and ang < 0.1, (pos, ang)


@pytest.mark.slow
def test_without_its_odometry_the_body_is_posed_only_where_seen(tmp_path: Path) -> None:
    truth = _write(tmp_path / "p", odometry=False)
    run = _run(tmp_path / "p")
    assert sorted(run.trajectories()["wand"]) == [s for i, s in enumerate(sorted(truth)) if i in SEEN]
    assert "moving body wand: posed at 3 of 12 stamps, 9 not posed: none of its tags seen" in run.summary()
    assert "odometry of moving body" not in run.summary()


@pytest.mark.slow
def test_amnesia_carries_a_moving_body_by_its_odometry(tmp_path: Path) -> None:
    """Each stamp solved on its own: the wand's previous pose carried by its odometry poses it at
    the stamps it is not seen at (there exactly the previous pose moved by the odometry), the rig
    at every stamp from the room's tags."""
    truth = _write(tmp_path / "p", amnesia=True)
    run = _run(tmp_path / "p")
    summary = run.summary()
    assert "amnesia: every stamp solved on its own from the config's priors (12 posed)" in summary
    assert "amnesia: moving body wand's pose carried from the previous stamp (its odometry)" in summary
    ours = run.trajectories()["wand"]
    assert sorted(ours) == sorted(truth)
    # measured 2.9 mm, 0.24 deg (one stamp's view alone: the rig's own error reaches 19 mm there,
    # the room's tags 1-3 being estimated again at every stamp)
    pos, ang = _errors_mm_deg(ours, truth)
    assert pos < 5.0 and ang < 0.5, (pos, ang)
    stamps = sorted(truth)
    for a, b in pairwise(stamps[1:11]):  # unseen at b: the odometry's motion exactly
        got, want = invert_T(ours[a]) @ ours[b], invert_T(truth[a]) @ truth[b]
        assert np.linalg.norm(got[:3, 3] - want[:3, 3]) < 1e-6, (a, b)


@pytest.mark.slow
def test_static_cameras_fuse_the_watched_body_odometry(tmp_path: Path) -> None:
    """Static cameras watching one moving body with odometry: its odometry links its poses, which
    then exist at every stamp (the map is the cameras' body frame: it has no pose)."""
    truth = _write(tmp_path / "p", static=True)
    run = _run(tmp_path / "p")
    summary = run.summary()
    assert "odometry of moving body wand: 12 messages on /wand/odom" in summary
    assert "static cameras: 2 on rig, one pose for every stamp" in summary and "watched:" not in summary
    ours = run.trajectories()["wand"]
    rig_T_map = invert_T(rig_path(N)[0])
    pos, ang = _errors_mm_deg(ours, {s: rig_T_map @ T for s, T in truth.items()})
    assert sorted(ours) == sorted(truth)
    assert pos < 1.0 and ang < 0.1, (pos, ang)


@pytest.mark.slow
def test_amnesia_carries_a_moving_body_by_its_fake_odometry(tmp_path: Path) -> None:
    """No odometry in the config, the wand's fake odometry: each stamp it is not seen at holds its
    previous pose (TagSLAM's bolted pose and identity link), the others are its own solve."""
    folder = tmp_path / "p"
    truth = _write(folder, odometry=False, amnesia=True)
    (folder / "tagslam.yaml").write_text(_wand_config(False, True, fake=True))
    run = _run(folder)
    assert "amnesia: moving body wand's pose carried from the previous stamp (fake_odom noise 1 m" in run.summary()
    ours, stamps = run.trajectories()["wand"], sorted(truth)
    assert sorted(ours) == stamps
    for i in range(2, 11):  # unseen: the pose at stamp 1, carried
        assert np.allclose(ours[stamps[i]], ours[stamps[1]], atol=1e-9), i
    pos, ang = _errors_mm_deg(ours, {s: truth[s] for s in stamps[:2]})
    assert pos < 5.0 and ang < 0.5, (pos, ang)
    # stamp 11: the prior carried from stamp 1 (the wand turned ~90 degrees since) pulls on its
    # solve, as TagSLAM's identity link does: measured 5.8 mm, 0.54 deg
    pos, ang = _errors_mm_deg(ours, {stamps[11]: truth[stamps[11]]})
    assert pos < 20.0 and ang < 2.0, (pos, ang)


@pytest.mark.slow
def test_amnesia_carried_poses_have_their_covariance(tmp_path: Path) -> None:
    """A pose carried alone (the wand not seen) has the previous pose's covariance moved along
    plus the odometry's: it grows stamp by stamp until the wand is seen again, and the true
    error stays within it (TagSLAM's 1 mm bolt would claim less than the error)."""
    truth = _write(tmp_path / "p", amnesia=True)
    f = tmp_path / "p"
    run = run_tagslam_bag(
        f / "tagslam.yaml", f / "cameras.yaml", f / "camera_poses.yaml", f / "tag_detections.bag", None
    )
    stamps, st = sorted(truth), run.result.state
    assert sorted(s for _, s in run.result.moving_cov) == list(range(N))
    sigma = [float(np.sqrt(np.trace(run.result.moving_cov[(0, i)][3:, 3:]))) for i in range(N)]
    assert all(b > a for a, b in pairwise(sigma[1:11])), sigma  # carried: growing
    assert sigma[11] < sigma[10]  # seen again
    for i, ns in enumerate(stamps):
        err = float(np.linalg.norm(st.map_T_moving[(0, i)][:3, 3] - truth[ns][:3, 3]))
        assert err < 3 * sigma[i], (i, err, sigma[i])


@pytest.mark.slow
def test_fake_odometry_only_where_the_bag_gives_no_odometry(tmp_path: Path) -> None:
    """TagSLAM fakes odometry only for message sets without any: the rig's fake_odom_* is not
    used when the wand's odometry is (and is when it is not)."""
    folder = tmp_path / "p"
    _write(folder)
    fake = "     type: simple\n     fake_odom_translation_noise: 0.1\n     fake_odom_rotation_noise: 0.1\n"
    for odometry in (True, False):
        config = _wand_config(odometry, False).replace(
            " - rig:\n     is_static: false\n     type: simple\n", " - rig:\n     is_static: false\n" + fake
        )
        (folder / "tagslam.yaml").write_text(config)
        summary = _run(folder).summary()
        assert ("fake odometry: 11 identity links" in summary) != odometry, summary
        assert ("fake odometry of moving body wand: 11 identity links" in summary) != odometry
