"""The image-folder front-end with a moving body (issue #26 §3): ``uwhandles synth
--moving-handle`` makes a sequence whose handle carries its own tag board and its tags file in
TagSLAM's bodies layout puts the static tags on ``map`` and the board on the moving body
``handle`` (its stickers' ``body_T_tag`` from the generator's moving_body.yaml: a board's layout
is known by design), ``OUT/tags_moving.yaml``; ``vispose tagslam IMAGES`` writes ``trajectory_handle.tum`` from the solve.

A label on the handle rests on the board's pose seen from the camera (``cam_T_body``), fixed by
the one to four 2-inch stickers of the plate seen in that frame alone: near-frontal or single
sticker views hold it to 1-2 mm / 0.5-2 deg (1 sigma). Tag SLAM writes every pose, with its sigma
seen from the camera in ``trajectory_handle_sigma.csv``; the project drops the weak ones
(``vispose project new --max-body-sigma``, default 1 mm / 0.25 deg), counted and named, so that
every exported label is within 2 mm / 0.5 deg, and the export's ``pose_sigma`` of each label is
that camera-relative sigma carried to the object (``bodies.mounted_label``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vispose.keyed import load_yaml
from vispose.tagslam.tum import load_sigmas, load_tum, pose_sigmas
from vispose.transforms import invert_T, matrix_to_rotvec, pose7_to_T, rotation_angle

#: the project's default limit (m, rad), 1 sigma seen from the camera
LIMIT = (1e-3, math.radians(0.25))


@pytest.mark.gl
@pytest.mark.parametrize("seed", [0, 3])
def test_moving_handle_every_pose_written_weak_ones_dropped_by_the_project(
    headless_gl, tmp_path: Path, capsys: Any, seed: int
) -> None:
    import uwhandles.synth as synth
    from vispose.poses import load_pose_csv
    from vispose.tagslam.api import run_tagslam

    seq = synth.generate(
        tmp_path / "seq", preset="tiny", frames=8, seed=seed, scale=1.0, quiet=True, moving_handle=True
    )  # full resolution: the 2-inch stickers 20-60 px wide
    tags = seq.out_dir / "tags_moving.yaml"  # the generator's tag SLAM input with the board on its body
    truth = load_tum(seq.ground_truth / "trajectory_handle.tum")
    true_cam = load_pose_csv(seq.camera_poses)
    names = sorted(true_cam)
    slam = tmp_path / "slam"
    run = run_tagslam(seq.images_dir, seq.camchain, tags, slam)
    g = run.graph
    # tag SLAM writes every pose it solved, and each one's sigma seen from the camera
    ours = load_tum(slam / "trajectory_handle.tum")
    assert sorted(ours) == [f * 10**9 for f in sorted(g.world_T_body["handle"])] and set(ours) <= set(truth)
    (line,) = [ln for ln in run.summary().splitlines() if ln.startswith("moving body handle")]
    assert line.startswith(f"moving body handle: posed in {len(ours)} of 8 frames") and "dropped" not in line
    table = load_sigmas(slam / "trajectory_handle_sigma.csv")
    assert table.cam is not None and sorted(table.cam) == sorted(ours)
    for f, cov in g.cam_body_cov["handle"].items():
        assert np.allclose(table.cam[f * 10**9], pose_sigmas(cov), rtol=1e-5)
    # each one's covariance seen from the camera is honest: the true error of cam_T_body within
    # 2 sigma on >= 90 %, and not more than 2x wide (6-dof Mahalanobis mean >= 6 / 4)
    z_pos, z_rot, maha = [], [], []
    for f, world_T_body in g.world_T_body["handle"].items():
        cam_T_body = invert_T(g.world_T_cam[f]) @ world_T_body
        true_T = invert_T(true_cam[names[f]]) @ truth[f * 10**9]
        cov = g.cam_body_cov["handle"][f]
        z_pos.append(np.linalg.norm(cam_T_body[:3, 3] - true_T[:3, 3]) / np.sqrt(np.trace(cov[3:, 3:])))
        z_rot.append(rotation_angle(cam_T_body[:3, :3], true_T[:3, :3]) / np.sqrt(np.trace(cov[:3, :3])))
        d = invert_T(cam_T_body) @ true_T  # the error in the body frame (rotation first), as the covariance
        e = np.concatenate([matrix_to_rotvec(d[:3, :3]), d[:3, 3]])
        maha.append(float(e @ np.linalg.solve(cov, e)))
    assert np.mean(np.array(z_pos) <= 2) >= 0.9 and np.mean(np.array(z_rot) <= 2) >= 0.9, (z_pos, z_rot)
    assert np.mean(maha) >= 1.5, maha
    # the map pose's covariance carries the same other minima as the camera-relative one: never
    # held tighter in rotation than the body is seen from the camera (the camera is held too)
    for f, cov in g.cam_body_cov["handle"].items():
        world = g.body_cov["handle"][f]
        assert np.trace(world[:3, :3]) >= 0.8 * np.trace(cov[:3, :3]), (f, pose_sigmas(world), pose_sigmas(cov))
    weak = {names[f] for f, c in g.cam_body_cov["handle"].items() if not _within(pose_sigmas(c), LIMIT)}
    assert weak  # the sequence has weak poses
    # the project drops them, named with their sigmas; every label of the handle within 2 mm /
    # 0.5 deg of the truth, its pose_sigma honest
    capsys.readouterr()
    labels = _export(seq, slam, tmp_path)
    said = capsys.readouterr().err
    assert f"{len(weak)} dropped as held worse than 1 mm / 0.25 deg (1 sigma seen from the camera" in said, said
    assert all(f"{n} (" in said for n in weak), said
    assert set(labels) == {names[s // 10**9] for s in ours} - weak
    moving = load_yaml(seq.ground_truth / "moving_body.yaml").value
    body_T_obj = pose7_to_T(moving["objects"][1]["body_T_obj"])
    errors = {}
    for name, (cam_T_obj, sigma) in labels.items():
        want = invert_T(true_cam[name]) @ truth[int(Path(name).stem) * 10**9] @ body_T_obj
        mm = 1e3 * float(np.linalg.norm(cam_T_obj[:3, 3] - want[:3, 3]))
        deg = float(np.degrees(rotation_angle(cam_T_obj[:3, :3], want[:3, :3])))
        errors[name] = (mm, deg, mm / sigma["t_mm"], deg / sigma["rot_deg"])
    assert len(labels) >= 3 and all(mm <= 2.0 and deg <= 0.5 for mm, deg, _, _ in errors.values()), errors
    assert all(zt <= 2 and zr <= 2 for _, _, zt, zr in errors.values()), errors


def _within(sigmas: tuple[float, float], limit: tuple[float, float]) -> bool:
    pos, rot_deg = sigmas
    return pos <= limit[0] and math.radians(rot_deg) <= limit[1]


def _export(seq: Any, slam: Path, tmp_path: Path) -> dict[str, tuple[np.ndarray, dict[str, Any]]]:
    """``project new --body-poses`` (default limit) -> the handle's body_T_obj known by design
    (its fit covariance ~0: the label's sigma is the body's) -> export: ``{image: (cam_T_obj,
    pose_sigma)}`` of the handle."""
    from vispose.cli import main as vispose_main
    from vispose.project import load_project, save_project
    from vispose.project.uncertainty import PoseUncertainty

    project, out = tmp_path / "p.vispose.json", tmp_path / "labels.json"
    assert vispose_main(["project", "new", "--images", str(seq.images_dir), "--camera", str(seq.camchain),
                         "--poses", str(slam / "camera_poses.csv"), "--models", str(seq.models),
                         "--objects", str(seq.objects), "--body-poses", str(slam), "-o", str(project)]) == 0  # fmt: skip
    p = load_project(project)
    inst = p.instance(1)
    exact = PoseUncertainty(np.eye(6) * 1e-14, inst.pose[:3, 3], np.array([0.0, 0.0, 1.0]), "-", 1.0, "clicks", True)
    p.set_pose(1, inst.pose, uncertainty=exact)
    save_project(p, project)
    assert vispose_main(["export", str(project), "-o", str(out), "--quiet"]) == 0
    coco = json.loads(out.read_text())
    names = {im["id"]: im["file_name"] for im in coco["images"]}
    return {
        Path(names[a["image_id"]]).name: (pose7_to_T(a["pose"]), a["pose_sigma"])
        for a in coco["annotations"]
        if a["instance_id"] == 1
    }


# ------------------------------------------------------------------ the bag front-end

WAND = (
    " - wand:\n     is_static: false\n     type: board\n     board:\n       tag_start_id: 20\n"
    "       tag_size: 0.1\n       tag_spacing: 0.5\n       tag_rows: 2\n       tag_columns: 2\n"
    "       tag_position_noise: 0.0005\n       tag_rotation_noise: 0.0005\n"
)


def _write_wand_scene(folder: Path, n: int, noise_px: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """TagSLAM's files and a bag: the fixtures' room (tags 0-3, tag 0 given), a one-camera rig on
    the fixtures' path 1.6 m above it looking down, and a moving 2x2 board ``wand`` (0.1 m tags)
    drawn anew at each stamp 0.7-1.0 m below the camera, tilted up to 0.35 rad; corners with
    ``noise_px`` noise (the config's pixel_noise 1). Returns the true map_T_rig and map_T_wand."""
    from tagslam_bag_fixtures import (
        CONFIG,
        T0_NS,
        TAGS_TS,
        camera_pose_yaml,
        camera_yaml,
        rig_path,
        tag_detections,
        write_bag,
    )

    folder.mkdir(parents=True)
    head = CONFIG.split(" - board:")[0]
    (folder / "tagslam.yaml").write_text(head + " - rig:\n     is_static: false\n     type: simple\n" + WAND)
    (folder / "cameras.yaml").write_text(camera_yaml("cam0"))
    (folder / "camera_poses.yaml").write_text(camera_pose_yaml("cam0", "1.0e12"))
    from vispose.transforms import make_T, rotvec_to_matrix

    rng = np.random.default_rng(5)
    step = 0.15  # tag_size (1 + tag_spacing)
    board = {20 + 2 * r + c: make_T(np.eye(3), [c * step, r * step, 0.0]) for r in range(2) for c in range(2)}
    rigs, wands, messages = rig_path(n), [], []
    for i, map_T_rig in enumerate(rigs):
        below = map_T_rig @ make_T(np.eye(3), [*rng.uniform(-0.15, 0.15, 2), rng.uniform(0.7, 1.0)])
        # the board's face (+z, TagSLAM's tag frame) towards the camera, tilted and turned
        tilt = make_T(rotvec_to_matrix([np.pi + rng.uniform(-0.35, 0.35), rng.uniform(-0.35, 0.35), 0.0]), np.zeros(3))
        map_T_wand = (
            below @ tilt @ make_T(rotvec_to_matrix([0.0, 0.0, rng.uniform(-np.pi, np.pi)]), [-0.075, -0.075, 0])
        )
        wands.append(map_T_wand)
        tags = {**TAGS_TS, **{t: (map_T_wand @ T, 0.1) for t, T in board.items()}}
        seen = tag_detections(map_T_rig, tags, rng, noise_px, facing=True)
        messages.append((T0_NS + i * 100_000_001, 0, seen))
    write_bag(folder / "tag_detections.bag", "ros1", messages)
    return rigs, wands


@pytest.mark.slow
def test_bag_writes_every_moving_body_pose_with_its_sigma_seen_from_the_rig(tmp_path: Path) -> None:
    """The bag front-end writes every pose of the wand (as TagSLAM does) and each one's sigma
    seen from the rig (``RigResult.moving_rig_cov``: the solver's ``body_T_rig``); that sigma is
    honest: the true ``rig_T_wand`` error within 2 sigma on >= 90 % of stamps, not 2x wide."""
    from vispose.tagslam.rig_api import BagOptions, run_tagslam_bag

    folder = tmp_path / "scene"
    rigs, wands = _write_wand_scene(folder, 40, 1.0)
    args = [folder / f for f in ("tagslam.yaml", "cameras.yaml", "camera_poses.yaml", "tag_detections.bag")]
    run = run_tagslam_bag(*args, tmp_path / "out", BagOptions())
    res, k = run.result, run.problem.moving.index("wand")
    ours = load_tum(tmp_path / "out" / "trajectory_wand.tum")
    posed = sorted(s for (b, s) in res.state.map_T_moving if b == k)
    assert len(posed) >= 36 and sorted(ours) == [int(run.stamps_ns[s]) for s in posed]
    table = load_sigmas(tmp_path / "out" / "trajectory_wand_sigma.csv")
    assert table.cam is not None and sorted(table.cam) == sorted(ours)
    inside, maha = [], []
    for s in posed:
        cov = res.moving_rig_cov[(k, s)]
        assert np.allclose(table.cam[int(run.stamps_ns[s])], pose_sigmas(cov), rtol=1e-5)
        rig_T_wand = invert_T(res.state.map_T_rig[s]) @ res.state.map_T_moving[(k, s)]
        d = invert_T(rig_T_wand) @ invert_T(rigs[s]) @ wands[s]  # the error, body frame
        e = np.concatenate([matrix_to_rotvec(d[:3, :3]), d[:3, 3]])
        inside.append((np.linalg.norm(e[3:]) <= 2 * np.sqrt(np.trace(cov[3:, 3:])),
                       np.linalg.norm(e[:3]) <= 2 * np.sqrt(np.trace(cov[:3, :3]))))  # fmt: skip
        maha.append(float(e @ np.linalg.solve(cov, e)))
    assert np.all(np.mean(inside, axis=0) >= 0.9), np.mean(inside, axis=0)
    # 6 expected (measured 6.1); the world covariance of the same poses reads 3.2 here: too wide
    assert 3.5 <= np.mean(maha) <= 12, np.mean(maha)
