"""TagSLAM's ``amnesia`` and fake odometry (vispose/tagslam/amnesia.py, fake_odom.py): synthetic
bags written here (tests/fixtures/tagslam_bag_fixtures.py) and TagSLAM's test_15 where present."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from paths import REALDATA
from tagslam_bag_fixtures import CONFIG, T0_NS, write_bag, write_problem

from vispose.tagslam.amnesia import CARRIED_SIGMA, MotionPrior, carried_prior
from vispose.tagslam.compare import compare_trajectories, load_reference_trajectories
from vispose.tagslam.fake_odom import fake_odom_links, motion_covariance
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.tagslam.tum import load_tum
from vispose.transforms import make_T, rotvec_to_matrix

TEST_15 = REALDATA / "tagslam_test" / "test_15"
FAKE_T = "     fake_odom_translation_noise: 0.2\n"
FAKE = FAKE_T + "     fake_odom_rotation_noise: 0.1\n"
MOVING = "     is_static: false\n"


def _solve(folder: Path, config: str, messages: list | None = None):
    (folder / "tagslam.yaml").write_text(config)
    if messages is not None:
        (folder / "tag_detections.bag").unlink(missing_ok=True)
        write_bag(folder / "tag_detections.bag", "ros1", messages)
    files = [folder / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    return run_tagslam_bag(*files, None, BagOptions(covariances=False))


def _perturbed(messages: list, stamp_index: int, tag: int, shift_px: float) -> list:
    """The messages with ``tag``'s corners moved by ``shift_px`` (u) at one stamp (both cameras)."""
    stamps = sorted({ns for ns, _, _ in messages})
    out = []
    for ns, c, dets in messages:
        if ns == stamps[stamp_index]:
            dets = [(t, uv + np.array([shift_px, 0.0]) if t == tag else uv, T_, s) for t, uv, T_, s in dets]
        out.append((ns, c, dets))
    return out


def test_config_reads_amnesia_and_fake_odometry(tmp_path: Path) -> None:
    text = CONFIG.replace("default_body: room\n", "default_body: room\namnesia: true\n")
    (tmp_path / "a.yaml").write_text(text.replace(MOVING, MOVING + FAKE))
    cfg = load_tagslam_config(tmp_path / "a.yaml")
    assert cfg.amnesia and cfg.body("rig").fake_odom == (0.1, 0.2)
    assert not any("amnesia" in k or "fake_odom" in k for k in cfg.ignored)
    # TagSLAM uses fake odometry only where both noises are > 0
    (tmp_path / "b.yaml").write_text(text.replace(MOVING, MOVING + FAKE_T))
    assert load_tagslam_config(tmp_path / "b.yaml").body("rig").fake_odom is None
    (tmp_path / "c.yaml").write_text(CONFIG)
    assert not load_tagslam_config(tmp_path / "c.yaml").amnesia


def test_carried_prior_and_fake_links_hold_the_identity_motion() -> None:
    """The carried prior adds TagSLAM's 1 mm / 1 mrad bolt to the fake odometry's motion; the
    batch's links are one identity per consecutive stamp pair at the body's sigmas."""
    x = make_T(rotvec_to_matrix([0.3, -0.5, 0.2]), [1.2, -0.4, 0.9])
    noise = (0.02, 0.01)
    sig = np.array([noise[0]] * 3 + [noise[1]] * 3)
    assert np.allclose(motion_covariance(noise), np.diag(sig**2))
    T, R = carried_prior(x, MotionPrior(noise))
    assert T is x
    assert np.allclose(np.linalg.inv(R.T @ R), np.diag(sig**2) + np.eye(6) * CARRIED_SIGMA**2)
    links = fake_odom_links(3, noise)
    assert [(a, b) for a, b, _, _ in links] == [(0, 1), (1, 2)]
    assert all(np.allclose(d, np.eye(4)) and np.allclose(sg, sig) for _, _, d, sg in links)


@pytest.mark.slow
def test_amnesia_forgets_other_stamps(tmp_path: Path) -> None:
    """With amnesia, a stamp's pose depends on that stamp's observations only: moving tag 1's
    corners at stamp 3 leaves every other stamp's pose as it was; the batch solve (which maps
    tag 1 from every stamp) moves them."""
    truth = write_problem(tmp_path, n_stamps=10)
    messages = truth["messages"]
    amnesic = CONFIG.replace("default_body: room\n", "default_body: room\namnesia: true\n")
    a0 = _solve(tmp_path, amnesic)
    assert len(a0.map_T_rig) == 10 and any(n.startswith("amnesia: every stamp") for n in a0.notes)
    a1 = _solve(tmp_path, amnesic, _perturbed(messages, 3, 1, 2.0))
    b0 = _solve(tmp_path, CONFIG, messages)
    b1 = _solve(tmp_path, CONFIG, _perturbed(messages, 3, 1, 2.0))
    others = [s for s in range(10) if s != 3]
    moved_a = max(float(np.abs(a1.map_T_rig[s] - a0.map_T_rig[s]).max()) for s in others)
    moved_b = max(float(np.abs(b1.map_T_rig[s] - b0.map_T_rig[s]).max()) for s in others)
    print("moved", moved_a, moved_b)
    assert moved_a < 1e-7 < 1e-5 < moved_b
    assert float(np.abs(a1.map_T_rig[3] - a0.map_T_rig[3]).max()) > 1e-6
    # each stamp still near the truth (0.05 px corners), less so than the batch: cam1 has no
    # extrinsic prior, so within one stamp its views hold only its own extrinsic, and the rig
    # rests on cam0's one view of tag 0 (31 px wide at f 250 px: ~1 cm per mrad of tilt at 1.6 m)
    err_a = [
        np.linalg.norm(a0.map_T_rig[s][:3, 3] - truth["map_T_rig"][ns][:3, 3]) for s, ns in enumerate(truth["stamps"])
    ]
    err_b = [
        np.linalg.norm(b0.map_T_rig[s][:3, 3] - truth["map_T_rig"][ns][:3, 3]) for s, ns in enumerate(truth["stamps"])
    ]
    print("max error amnesia / batch (m)", max(err_a), max(err_b))
    assert max(err_a) < 5e-2 and max(err_b) < 1e-2


@pytest.mark.slow
def test_fake_odometry_poses_a_stamp_without_tags(tmp_path: Path) -> None:
    """Fake odometry on the moving rig (no odometry in the bag): TagSLAM poses an empty message
    set through it; so do we, and the summary says how many."""
    truth = write_problem(tmp_path, n_stamps=8)
    messages = list(truth["messages"])
    gap = T0_NS + 8 * 100_000_001
    messages += [(gap, 0, []), (gap, 1, [])]
    messages += [(ns + 2 * 100_000_001, c, d) for ns, c, d in truth["messages"] if ns == truth["stamps"][-1]]
    config = CONFIG.replace(MOVING, MOVING + FAKE)
    run = _solve(tmp_path, config, messages)
    assert 8 in run.map_T_rig and len(run.map_T_rig) == 10
    assert any("1 stamps without a tag posed through them alone" in n for n in run.notes)
    plain = _solve(tmp_path, CONFIG, messages)
    assert 8 not in plain.map_T_rig and not plain.notes


@pytest.mark.slow
@pytest.mark.skipif(not TEST_15.is_dir(), reason="TagSLAM regression data (shared/realdata) absent")
def test_test15_amnesia_matches_tagslam(tmp_path: Path) -> None:
    """TagSLAM's test_15 (two static cameras, a moving cube, amnesia, fake odometry): its
    reference holds the last two stamps (amnesia clears TagSLAM's stamp list); measured 0.07 mm,
    0.011 deg (the batch solve without amnesia: 10.1 mm)."""
    files = [TEST_15 / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag.bz2")]
    run_tagslam_bag(*files, tmp_path, BagOptions(covariances=False))
    ref = load_reference_trajectories(TEST_15 / "reference.bag.bz2")["cube"]
    cmp = compare_trajectories(load_tum(tmp_path / "trajectory_cube.tum"), ref, False)
    fig = cmp.figures()
    print("test_15", fig)
    assert fig["posed_pct"] == 100.0 and fig["pos_median_mm"] < 1.0 and fig["ang_median_deg"] < 0.1


@pytest.mark.slow
def test_amnesia_carries_the_pose_through_odometry_and_fake_odometry(tmp_path: Path) -> None:
    """Stamps 4-7 see no tag: with the bag's odometry TagSLAM's amnesia poses them from the
    previous pose and the odometry's motion (near the truth), with fake odometry at the previous
    pose, without either not at all."""
    from test_tagslam_odometry import BODY_T_IMU, ODOM_T_MAP, _config

    truth = write_problem(tmp_path, n_stamps=12)
    blind = set(truth["stamps"][4:8])
    messages = [(ns, c, [] if ns in blind else dets) for ns, c, dets in truth["messages"]]
    odometry = [(ns, ODOM_T_MAP @ T @ BODY_T_IMU) for ns, T in truth["map_T_rig"].items()]
    (tmp_path / "tag_detections.bag").unlink()
    write_bag(tmp_path / "tag_detections.bag", "ros1", messages, odometry=odometry)
    amnesia = "default_body: room\namnesia: true\n"
    files = [tmp_path / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    (tmp_path / "tagslam.yaml").write_text(_config().replace("default_body: room\n", amnesia))
    run = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    assert sorted(run.map_T_rig) == list(range(12))
    for s in range(4, 8):
        ns = truth["stamps"][s]
        assert np.linalg.norm(run.map_T_rig[s][:3, 3] - truth["map_T_rig"][ns][:3, 3]) < 5e-2
    assert "carried from the previous one by the bag's odometry" in " ".join(run.notes)
    (tmp_path / "tagslam.yaml").write_text(
        CONFIG.replace("default_body: room\n", amnesia).replace(MOVING, MOVING + FAKE)
    )
    fake = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    assert sorted(fake.map_T_rig) == list(range(12))
    assert all(np.allclose(fake.map_T_rig[s], fake.map_T_rig[3]) for s in range(4, 8))
    (tmp_path / "tagslam.yaml").write_text(CONFIG.replace("default_body: room\n", amnesia))
    plain = run_tagslam_bag(*files, None, BagOptions(covariances=False))
    assert sorted(plain.map_T_rig) == [0, 1, 2, 3, 8, 9, 10, 11]


@pytest.mark.slow
@pytest.mark.parametrize("amnesia", [False, True])
def test_fake_odometry_of_a_watched_body(tmp_path: Path, amnesia: bool) -> None:
    """Static cameras watching the moving room (test_static_cameras's scene) with fake
    odometry on the room: a stamp with no tag seen is posed between its neighbours, in the batch
    (the room's own links) and under amnesia (the carried prior)."""
    from test_static_cameras import _watched_config

    truth = write_problem(tmp_path, n_stamps=10)
    blind = truth["stamps"][5]
    messages = [(ns, c, [] if ns == blind else dets) for ns, c, dets in truth["messages"]]
    config = _watched_config(with_board=False).replace(
        " - room:\n     is_static: false\n", " - room:\n     is_static: false\n" + FAKE
    )
    _solve(tmp_path, ("amnesia: true\n" if amnesia else "") + config, messages)
    run = _solve(tmp_path, ("amnesia: true\n" if amnesia else "") + config)
    assert run.problem.static_rig
    room = run.trajectories()["room"]
    assert sorted(room) == truth["stamps"]
    p = [room[truth["stamps"][k]][:3, 3] for k in (4, 5, 6)]
    step = float(np.linalg.norm(p[2] - p[0]))
    assert np.linalg.norm(p[1] - p[0]) <= step + 1e-3 and np.linalg.norm(p[1] - p[2]) <= step + 1e-3
    want = (
        "amnesia: moving body room's pose carried" if amnesia else "fake odometry of moving body room: 9 identity links"
    )
    assert any(n.startswith(want) for n in run.notes), run.notes
