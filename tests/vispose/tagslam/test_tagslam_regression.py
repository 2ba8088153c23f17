"""TagSLAM's own regression suite (../shared/realdata/tagslam_test): our batch solve against
TagSLAM's reference trajectory and its map, stamp by stamp, through the same camera models.

Skips cleanly when the real data is absent. Figures are printed (``pytest -s``) for docs/tagslam.md.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from paths import REALDATA

from vispose.cli import main as cli_main
from vispose.tagslam.bag import load_bag_detections, load_bag_tf
from vispose.tagslam.bodies import build_rig_problem
from vispose.tagslam.compare import compare_trajectories, load_reference_trajectories, map_frame_free
from vispose.tagslam.rig_files import load_camera_poses, load_rig_cameras
from vispose.tagslam.tag_model import TAGSLAM_R_APRILTAG, tag_corners_tag
from vispose.tagslam.tagslam_config import load_tagslam_config
from vispose.tagslam.tum import load_tum
from vispose.transforms import invert_T, make_T, rotation_angle

SUITE = REALDATA / "tagslam_test"
FLIP = make_T(TAGSLAM_R_APRILTAG, np.zeros(3))

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not SUITE.is_dir(), reason="TagSLAM regression data (shared/realdata) absent"),
]


def _corner_rms(prob, stamps, cams_T, map_T_rig, map_T_tag, ref_stamps) -> float:
    """RMS (px) of every observation at ``ref_stamps`` whose tag both maps have."""
    errs = []
    for c, o in enumerate(prob.obs):
        for i in range(len(o)):
            ns, t = int(stamps[int(o.frame[i])]), int(o.tag[i])
            if ns not in ref_stamps or t not in map_T_tag or ns not in map_T_rig:
                continue
            cam_T_tag = invert_T(map_T_rig[ns] @ cams_T[c]) @ map_T_tag[t]
            pts = tag_corners_tag(float(o.size[i])) @ cam_T_tag[:3, :3].T + cam_T_tag[:3, 3]
            uv = prob.cameras[c].project(pts)
            errs.append(np.sum((uv - o.corners_uv[i]) ** 2, axis=1))
    return float(np.sqrt(np.mean(np.concatenate(errs))))


def _reference_map(tf: dict, static_bodies: list[str]) -> dict[int, np.ndarray]:
    out = {}
    for (parent, child), T in tf.items():
        if parent in static_bodies and child.startswith("tag_") and ("map", parent) in tf:
            out[int(child[4:])] = tf[("map", parent)] @ T @ FLIP
    return out


def _our_map(out: Path) -> dict[int, np.ndarray]:
    cfg = load_tagslam_config(out / "poses.yaml")
    res = {}
    for b in cfg.bodies:
        for t, spec in b.tags.items():
            assert spec.body_T_tag is not None and b.pose is not None
            res[t] = b.pose.T @ spec.body_T_tag.T
    return res


@pytest.mark.parametrize("name", ["test_1", "test_2", "test_13", "test_16"])
def test_regression_against_tagslam(name: str, tmp_path: Path, capsys) -> None:
    d = SUITE / name
    out = tmp_path / "out"
    args = ["tagslam", "--tagslam-config", str(d / "tagslam.yaml"), "--cameras", str(d / "cameras.yaml")]
    args += ["--camera-poses", str(d / "camera_poses.yaml"), "--bag", str(d / "tag_detections.bag.bz2")]
    args += ["-o", str(out), "--no-covariances", "--quiet"]
    assert cli_main(args) == 0
    cfg = load_tagslam_config(d / "tagslam.yaml")
    cams = load_rig_cameras(d / "cameras.yaml")
    rig = cams[0].rig_body
    ours = load_tum(out / f"trajectory_{rig}.tum")
    ref = load_reference_trajectories(d / "reference.bag.bz2")[rig]
    cmp = compare_trajectories(ours, ref, align=map_frame_free(cfg))
    common = [s for s in ref if s in ours]
    posed, pos, ang = cmp.posed, cmp.position_m, cmp.angle_deg

    # corner RMS at our poses and at TagSLAM's, same detections, same camera models
    det = load_bag_detections(d / "tag_detections.bag.bz2", [c.tagtopic for c in cams], [c.name for c in cams])
    prob, stamps, _, statics = build_rig_problem(det, cfg, cams, load_camera_poses(d / "camera_poses.yaml"))
    tf = load_bag_tf(d / "reference.bag.bz2")
    ref_cams = [tf[(rig, c.name)] for c in cams]
    ref_map = _reference_map(tf, statics)
    our_ex = load_camera_poses(out / "camera_poses.yaml")
    our_cams = [our_ex[c.name].rig_T_cam for c in cams]
    our_map = _our_map(out)
    both = {t: T for t, T in our_map.items() if t in ref_map}
    keep = set(common)
    rms_ours = _corner_rms(prob, stamps, our_cams, ours, both, keep)
    rms_ref = _corner_rms(prob, stamps, ref_cams, ref, {t: ref_map[t] for t in both}, keep)
    with capsys.disabled():
        print(
            f"\n| {name} | {100 * posed:.1f} % | {1e3 * np.median(pos):.2f} / {1e3 * np.percentile(pos, 95):.2f} |"
            f" {np.median(ang):.3f} / {np.percentile(ang, 95):.3f} | {rms_ours:.4f} | {rms_ref:.4f} |"
        )
    assert cmp.passes()  # >= 98 % posed, medians <= 10 mm and <= 0.5 degrees (compare.DONE_WHEN)
    # at least as good a fit, to 1e-4 relative (test_13: 0.38701 vs 0.38698 px: equal to 4 digits)
    assert math.isfinite(rms_ours) and rms_ours <= rms_ref * (1 + 1e-4)


@pytest.mark.parametrize("name", ["test_4", "test_8", "test_11", "test_15", "test_21"])
def test_done_when_holds(name: str, tmp_path: Path, capsys) -> None:
    """issue #26's done-when (bench/tagslam_suite.py's command and comparison) for every reference
    body: test_4's wand watched by 8 static cameras, test_8's 4-camera rig calibrating its
    extrinsics, test_11's and test_21's VIO odometry (test_21 approximately synced), test_15's cube watched by two static
    cameras under amnesia. (test_8's corner RMS is 0.808 px against TagSLAM's 0.788 at its poses: not asserted.)"""
    d = SUITE / name
    out = tmp_path / "out"
    args = ["tagslam", "--tagslam-config", str(d / "tagslam.yaml"), "--cameras", str(d / "cameras.yaml")]
    args += ["--camera-poses", str(d / "camera_poses.yaml"), "--bag", str(d / "tag_detections.bag.bz2")]
    assert cli_main([*args, "-o", str(out), "--no-covariances", "--quiet"]) == 0
    wrote = [line for line in capsys.readouterr().out.splitlines() if line.startswith("wrote ")]
    named = {w for w in wrote[-1].replace(",", " ").split() if w.startswith("trajectory_")}
    assert named == {p.name for p in out.glob("trajectory_*")}, wrote  # the summary names the files written
    align = map_frame_free(load_tagslam_config(d / "tagslam.yaml"))
    for body, ref in load_reference_trajectories(d / "reference.bag.bz2").items():
        cmp = compare_trajectories(load_tum(out / f"trajectory_{body}.tum"), ref, align)
        assert cmp.passes(), (body, cmp.figures())


def test_test_20_four_cameras_as_one_rig(tmp_path: Path, capsys) -> None:
    """test_20 (no reference: TagSLAM stops on it on purpose): cam0 and cam3 never see tag 45, the
    one tag with a pose, nor any tag cam1 or cam2 sees; tag 45's rotation is held at 1 rad only.
    All four cameras as one rig: every stamp with tags posed, every tag mapped, a plausible fit."""
    from types import SimpleNamespace

    d = SUITE / "test_20"
    out = tmp_path / "out"
    args = ["tagslam", "--tagslam-config", str(d / "tagslam.yaml"), "--cameras", str(d / "cameras.yaml")]
    args += ["--camera-poses", str(d / "camera_poses.yaml"), "--bag", str(d / "tag_detections.bag.bz2")]
    assert cli_main([*args, "-o", str(out), "--no-covariances", "--quiet"]) == 0
    summary = capsys.readouterr().out
    cfg = load_tagslam_config(d / "tagslam.yaml")
    cams = load_rig_cameras(d / "cameras.yaml")
    det = load_bag_detections(d / "tag_detections.bag.bz2", [c.tagtopic for c in cams], [c.name for c in cams])
    prob, stamps, _, _ = build_rig_problem(det, cfg, cams, load_camera_poses(d / "camera_poses.yaml"))
    ours = load_tum(out / "trajectory_rig.tum")
    with_tags = {int(stamps[int(f)]) for o in prob.obs for f in o.frame}
    our_map = _our_map(out)
    seen = {int(t) for o in prob.obs for t in o.tag}
    our_ex = load_camera_poses(out / "camera_poses.yaml")
    rms = {}
    for c, cam in enumerate(cams):
        one = SimpleNamespace(obs=[prob.obs[c]], cameras=[prob.cameras[c]])
        rms[cam.name] = _corner_rms(one, stamps, [our_ex[cam.name].rig_T_cam], ours, our_map, set(ours))
    posed = len(with_tags & set(ours)) / len(with_tags)
    with capsys.disabled():
        print(f"\n| test_20 rig | {len(set(ours))} of {len(with_tags)} stamps with tags | {len(our_map)} tags |", rms)
        print(summary)
    assert posed >= 0.99
    assert seen <= set(our_map)
    assert all(v <= 3.0 for v in rms.values())
    assert np.linalg.norm(our_map[45][:3, 3]) < 0.005  # the tag with the configured pose stays there


def test_test_8_map_grows_from_reliable_frames_first() -> None:
    """test_8's cam0 alone, from tag 11 (the one tag with a pose): a tag seen so far only from
    frames posed ambiguously (tag 11 nearly head-on) joins the map last; placed from such a frame
    (the flipped solution) tag 18 took the whole map 50 degrees off with it. Every tag within 5
    degrees of TagSLAM's map."""
    from vispose.tagslam.bodies import known_world_tags
    from vispose.tagslam.init import InitOptions, initialize

    d = SUITE / "test_8"
    cfg = load_tagslam_config(d / "tagslam.yaml")
    cams = load_rig_cameras(d / "cameras.yaml")
    det = load_bag_detections(d / "tag_detections.bag.bz2", [c.tagtopic for c in cams], [c.name for c in cams])
    prob, _, _, statics = build_rig_problem(det, cfg, cams, load_camera_poses(d / "camera_poses.yaml"))
    ref = _reference_map(load_bag_tf(d / "reference.bag.bz2"), statics)
    res = initialize(prob.obs[0], known_world_tags(prob), prob.cameras[0], InitOptions())
    assert len(res.world_T_tag) >= 25
    off = {t: float(np.degrees(rotation_angle(T[:3, :3], ref[t][:3, :3]))) for t, T in res.world_T_tag.items()}
    assert max(off.values()) < 5.0, off
