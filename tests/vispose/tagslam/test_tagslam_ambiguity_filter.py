"""TagSLAM's ambiguity_angle_threshold / max_ambiguity_ratio (vispose/tagslam/flip_risk.py): the
ratio is Schweighofer and Pinz's, an observation at risk of flipping initialises no pose, and a
stamp that only such observations see gets none (counted in the summary)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from tagslam_bag_fixtures import CAMERA, CONFIG, camera_detections, write_bag, write_problem

from vispose.errors import VisposeError
from vispose.tagslam.flip_risk import ambiguity_ratio, at_risk, withhold_poses
from vispose.tagslam.frame_filters import viewing_angle_deg
from vispose.tagslam.init import initialize
from vispose.tagslam.observations import make_observations
from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag
from vispose.tagslam.tag_model import tag_corners_tag
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.transforms import invert_T, make_T, rotvec_to_matrix


def _seen(tilt_deg: float, z: float, size: float, noise_px: float, n: int, seed: int = 0):
    """``n`` observations of a tag ``z`` m ahead (a little off the axis), turned about its x axis by
    ``tilt_deg``, corners with ``noise_px`` noise."""
    rng = np.random.default_rng(seed)
    cam_T_tag = make_T(rotvec_to_matrix([np.radians(tilt_deg), 0.0, 0.0]), [0.1 * z, 0.05 * z, z])
    pts = tag_corners_tag(size) @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]
    uv = CAMERA.project(pts)[None] + rng.normal(0.0, noise_px, (n, 4, 2))
    obs, bad = make_observations(np.arange(n), np.zeros(n, dtype=np.int64), np.full(n, size), uv, CAMERA)
    assert bad == 0
    return obs


def _brute_force_ratio(xy: np.ndarray, size: float, cam_T_tag: np.ndarray) -> float:
    """The same ratio by brute force: the object-space error over a fine grid of the tilt beta
    (the rest of the rotation as ``cam_T_tag``'s, seen from a camera turned to the tag's centre),
    the translation solved by least squares at each beta, the two lowest local minima compared."""
    t = cam_T_tag[:3, 3]
    R_t = Rotation.align_vectors([[0.0, 0.0, 1.0]], [t / np.linalg.norm(t)])[0].as_matrix()
    gamma, _, alpha = Rotation.from_matrix(R_t @ cam_T_tag[:3, :3]).as_euler("ZYZ")
    rays = (R_t @ np.c_[xy, np.ones(4)].T).T
    ImV = [np.eye(3) - np.outer(v, v) / (v @ v) for v in rays]
    A = np.concatenate(ImV)
    p = tag_corners_tag(size)
    betas = np.linspace(-np.pi, np.pi, 40001)[:-1]
    E = np.empty(len(betas))
    for k, b in enumerate(betas):
        R = Rotation.from_euler("ZYZ", [gamma, b, alpha]).as_matrix()
        rhs = -np.concatenate([M @ R @ q for M, q in zip(ImV, p)])
        tt = np.linalg.lstsq(A, rhs, rcond=None)[0]
        E[k] = np.sum((A @ tt - rhs) ** 2)
    minima = np.sort(E[(E < np.roll(E, 1)) & (E < np.roll(E, -1))])
    return 0.0 if len(minima) < 2 else float(minima[0] / minima[1])


def test_the_ratio_is_the_object_space_error_at_one_minimum_over_the_other() -> None:
    """Against brute force, on small tags at 1.2-3 m tilted 20-60 degrees with 0.3 px noise."""
    got = []
    for k, (tilt, z) in enumerate([(20.0, 3.0), (40.0, 2.0), (50.0, 1.2), (60.0, 2.5)]):
        obs = _seen(tilt, z, 0.08, 0.3, 1, seed=k)
        ours = float(ambiguity_ratio(obs)[0])
        ref = _brute_force_ratio(obs.xy_norm[0], 0.08, obs.ippe[0, 0])
        got.append((ours, ref))
        assert ours == pytest.approx(ref, rel=2e-3, abs=1e-6)
    assert max(r for _, r in got) > 0.3 and min(r for _, r in got) < 0.3  # both sides of TagSLAM's limit


def test_noise_free_corners_pin_the_pose_and_noise_on_a_small_far_tag_does_not() -> None:
    exact = _seen(45.0, 2.0, 0.05, 0.0, 1)
    assert float(ambiguity_ratio(exact)[0]) < 1e-6  # the true pose fits exactly: the flip cannot compete
    big = _seen(45.0, 1.0, 0.2, 0.3, 30)
    small = _seen(45.0, 3.0, 0.05, 0.3, 30)
    assert np.median(ambiguity_ratio(big)) < 0.05 < 0.5 < np.median(ambiguity_ratio(small))


def test_only_observations_seen_below_the_angle_are_at_risk() -> None:
    """A small far tag: nearly head-on its two poses fit alike too, but TagSLAM keeps it (the risk
    is a flip of a tilted tag); tilted 45 degrees it is at risk."""
    head_on = _seen(0.0, 3.0, 0.1, 0.3, 30)  # 8 px: noise alone tilts its pose by up to 29 degrees
    tilted = _seen(45.0, 3.0, 0.1, 0.3, 30)
    assert np.all(viewing_angle_deg(head_on) > 60.0) and np.median(ambiguity_ratio(head_on)) > 0.3
    assert not at_risk(head_on, 60.0, 0.3).any()
    risky = at_risk(tilted, 60.0, 0.3)
    assert np.array_equal(risky, (viewing_angle_deg(tilted) < 60.0) & (ambiguity_ratio(tilted) > 0.3))
    assert risky.mean() > 0.6
    assert not at_risk(tilted, 0.0, 0.3).any() and not at_risk(tilted, 60.0, 1.0).any()  # off


def test_config_reads_the_two_keys_with_tagslams_defaults(tmp_path: Path) -> None:
    (tmp_path / "d.yaml").write_text(CONFIG)
    d = load_tagslam_config(tmp_path / "d.yaml")
    assert d.ambiguity == (60.0, 0.3)
    text = CONFIG.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  ambiguity_angle_threshold: 45\n")
    (tmp_path / "t.yaml").write_text(text.replace("optimizer_mode", "max_ambiguity_ratio: 0.5\n  optimizer_mode"))
    cfg = load_tagslam_config(tmp_path / "t.yaml")
    assert cfg.ambiguity == (45.0, 0.5) and not any("ambiguity" in k for k in cfg.ignored)
    (tmp_path / "b.yaml").write_text(text.replace("45", "120"))
    with pytest.raises(VisposeError, match="ambiguity_angle_threshold"):
        load_tagslam_config(tmp_path / "b.yaml")


def _two_tags():
    """Frames 0-3 see tag 0 (known) and tag 1 (0.5 m beside it) 1.5 m ahead; frame 4 tag 0 only."""
    world_T_tag = {
        0: make_T(rotvec_to_matrix([0.2, 0.0, 0.0]), [-0.25, 0.0, 1.5]),
        1: make_T(rotvec_to_matrix([0.0, 0.3, 0.0]), [0.25, 0.05, 1.6]),
    }
    frames, tags, uvs = [], [], []
    for f in range(5):
        world_T_cam = make_T(rotvec_to_matrix([0.02 * f, -0.03 * f, 0.0]), [0.05 * f, 0.02 * f, 0.0])
        for t in (0, 1) if f < 4 else (0,):
            cam_T_tag = invert_T(world_T_cam) @ world_T_tag[t]
            frames.append(f), tags.append(t)
            uvs.append(CAMERA.project(tag_corners_tag(0.2) @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]))
    n = len(frames)
    obs, bad = make_observations(np.array(frames), np.array(tags), np.full(n, 0.2), np.array(uvs), CAMERA)
    assert bad == 0
    return obs, world_T_tag


def test_withheld_observations_pose_no_frame_and_place_no_tag() -> None:
    """Initialisation (init.py) without the IPPE poses of some observations: a frame whose known
    tags offer none is not posed, a tag none of whose observations offers one is not placed; the
    others are as before."""
    obs, world_T_tag = _two_tags()
    plain = initialize(obs, {0: world_T_tag[0]}, CAMERA)
    assert sorted(plain.frames) == [0, 1, 2, 3, 4] and np.allclose(plain.world_T_tag[1], world_T_tag[1], atol=1e-6)
    frame4 = initialize(withhold_poses(obs, obs.frame == 4), {0: world_T_tag[0]}, CAMERA)
    assert sorted(frame4.frames) == [0, 1, 2, 3] and frame4.unposed_frames == [4]
    tag1 = initialize(withhold_poses(obs, obs.tag == 1), {0: world_T_tag[0]}, CAMERA)
    assert 1 not in tag1.world_T_tag and tag1.unmapped_tags == [1] and sorted(tag1.frames) == [0, 1, 2, 3, 4]
    for f in range(5):  # the frames are posed from tag 0 alone, scored on both: as before
        assert np.allclose(tag1.frames[f].world_T_cam, plain.frames[f].world_T_cam, atol=1e-6)


def _look_at(position: np.ndarray) -> np.ndarray:
    """``map_T_cam`` at ``position`` looking at the map origin (y of the image down the map's -y)."""
    z = -position / np.linalg.norm(position)
    x = np.cross([0.0, -1.0, 0.0], z)
    x /= np.linalg.norm(x)
    return make_T(np.stack([x, np.cross(z, x), z], axis=1), position)


@pytest.mark.slow
def test_a_stamp_seen_only_from_far_at_a_slant_gets_no_pose(tmp_path: Path) -> None:
    """Eight stamps as the bag fixture's (0.3 px noise), then one seen from 6 m at 50 degrees off the tags'
    normal with 0.5 px noise (tags of 8-16 px): every tag there is at risk of flipping, so (as TagSLAM) nothing
    poses that stamp and its observations are counted; with the threshold at 0 it is posed."""
    truth = write_problem(tmp_path, n_stamps=8, noise_px=0.3)
    rng = np.random.default_rng(3)
    a = np.radians(50.0)
    far = _look_at(6.0 * np.array([np.sin(a), 0.0, np.cos(a)]))
    ns = truth["stamps"][-1] + 100_000_001
    dets = camera_detections(far, rng, 0.5)
    messages = [*truth["messages"], (ns, 0, dets)]
    (tmp_path / "tag_detections.bag").unlink()
    write_bag(tmp_path / "tag_detections.bag", "ros1", messages)
    cfg, cams, poses, bag = (
        tmp_path / n for n in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")
    )
    run = run_tagslam_bag(cfg, cams, poses, bag, None, BagOptions(covariances=False))
    assert sorted(run.map_T_rig) == list(range(8))  # stamp 8, the far one, has no pose
    line = next(n for n in run.notes if n.startswith("observations not used to initialise a pose"))
    assert "ambiguity_angle_threshold 60 deg" in line and "max_ambiguity_ratio 0.3" in line
    n_risky = int(line.split("TagSLAM): ")[1].split(" ")[0])
    assert len(dets) >= 4 and n_risky > len(dets)  # the far stamp's, and a few small board tags elsewhere
    # those elsewhere join the solve (their stamps posed by other tags): only the far stamp's are not used
    assert run.unused[0] == {"at a stamp without a pose": len(dets)} and not run.unused[1]
    (tmp_path / "tagslam.yaml").write_text(
        CONFIG.replace("  pixel_noise: 1.0\n", "  pixel_noise: 1.0\n  ambiguity_angle_threshold: 0\n")
    )
    off = run_tagslam_bag(cfg, cams, poses, bag, None, BagOptions(covariances=False))
    assert 8 in off.map_T_rig and not any(n.startswith("observations not used to init") for n in off.notes)
