"""The image-folder front-end with a moving body (issue #26 §3): ``uwhandles synth
--moving-handle`` makes a sequence whose handle carries its own tag board and its tags file in
TagSLAM's bodies layout puts the static tags on ``map`` and the board on the moving body
``handle`` (its stickers' ``body_T_tag`` from the generator's moving_body.yaml: a board's layout
is known by design), ``OUT/tags_moving.yaml``; ``vispose tagslam IMAGES`` writes ``trajectory_handle.tum`` from the solve.

A label on the handle rests on the board's pose seen from the camera (``cam_T_body``), fixed by
the one to four 2-inch stickers of the plate seen in that frame alone: near-frontal or single
sticker views hold it to 1-2 mm / 0.5-2 deg (1 sigma). Such poses are dropped and counted
(``TagSlamOptions.max_body_sigmas``), so that every exported label is within 2 mm / 0.5 deg."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vispose.keyed import load_yaml
from vispose.tagslam.tum import load_tum
from vispose.transforms import invert_T, pose7_to_T, rotation_angle


@pytest.mark.gl
@pytest.mark.parametrize("seed", [0, 3])
def test_moving_handle_every_exported_label_within_2mm_half_degree(headless_gl, tmp_path: Path, seed: int) -> None:
    import uwhandles.synth as synth
    from vispose.poses import load_pose_csv
    from vispose.tagslam.api import TagSlamOptions, drop_weak_body_poses, run_tagslam

    seq = synth.generate(
        tmp_path / "seq", preset="tiny", frames=8, seed=seed, scale=1.0, quiet=True, moving_handle=True
    )  # full resolution: the 2-inch stickers 20-60 px wide
    tags = seq.out_dir / "tags_moving.yaml"  # the generator's tag SLAM input with the board on its body
    truth = load_tum(seq.ground_truth / "trajectory_handle.tum")
    true_cam = load_pose_csv(seq.camera_poses)
    names = sorted(true_cam)
    # every pose kept: each one's covariance seen from the camera is honest (the true error of
    # cam_T_body within 2 sigma on >= 90 %), and the weak ones are those whose labels miss
    every = run_tagslam(seq.images_dir, seq.camchain, tags, None, TagSlamOptions(max_body_sigmas=None))
    g = every.graph
    z_pos, z_rot = [], []
    for f, world_T_body in g.world_T_body["handle"].items():
        cam_T_body = invert_T(g.world_T_cam[f]) @ world_T_body
        true_T = invert_T(true_cam[names[f]]) @ truth[f * 10**9]
        cov = g.cam_body_cov["handle"][f]
        z_pos.append(np.linalg.norm(cam_T_body[:3, 3] - true_T[:3, 3]) / np.sqrt(np.trace(cov[3:, 3:])))
        z_rot.append(rotation_angle(cam_T_body[:3, :3], true_T[:3, :3]) / np.sqrt(np.trace(cov[:3, :3])))
    assert np.mean(np.array(z_pos) <= 2) >= 0.9 and np.mean(np.array(z_rot) <= 2) >= 0.9, (z_pos, z_rot)
    weak = drop_weak_body_poses(g, TagSlamOptions().max_body_sigmas).get("handle", {})
    assert all(p > 1e-3 or r > math.radians(0.25) for p, r in weak.values())

    slam = tmp_path / "slam"
    run = run_tagslam(seq.images_dir, seq.camchain, tags, slam)
    ours = load_tum(slam / "trajectory_handle.tum")
    assert run.weak_body.get("handle", {}) == weak
    assert f"moving body handle: posed in {len(ours)} of 8 frames" in run.summary()
    assert set(ours) <= set(truth) and not {f * 10**9 for f in weak} & set(ours)
    assert len(ours) >= 3
    # the world pose's covariance (body frame, rotation first): the true error within 2 sigma on >= 90 %
    pos = np.array([np.linalg.norm(T[:3, 3] - truth[s][:3, 3]) for s, T in ours.items()])
    ang = np.array([rotation_angle(T[:3, :3], truth[s][:3, :3]) for s, T in ours.items()])
    covs = run.graph.body_cov["handle"]
    assert sorted(covs) == sorted(run.graph.world_T_body["handle"])
    sig_pos = np.array([np.sqrt(np.trace(covs[s // 10**9][3:, 3:])) for s in ours])
    sig_rot = np.array([np.sqrt(np.trace(covs[s // 10**9][:3, :3])) for s in ours])
    assert np.mean(pos <= 2 * sig_pos) >= 0.9 and np.mean(ang <= 2 * sig_rot) >= 0.9, (pos, sig_pos, ang, sig_rot)
    # end to end: the solved trajectory -> project new --body-poses -> export: EVERY label of the
    # handle within 2 mm / 0.5 deg of the true cam_T_obj
    _export_matches_truth(seq, slam, tmp_path, {names[s // 10**9] for s in ours})
    # the sequence has weak poses, dropped and named
    assert (
        weak and f"{len(weak)} dropped: held worse than 1 mm / 0.25 deg (1 sigma, seen from the camera" in run.summary()
    )


def _export_matches_truth(seq: Any, slam: Path, tmp_path: Path, posed: set[str]) -> None:
    import json

    from vispose.cli import main as vispose_main
    from vispose.poses import load_pose_csv

    project, out = tmp_path / "p.vispose.json", tmp_path / "labels.json"
    assert vispose_main(["project", "new", "--images", str(seq.images_dir), "--camera", str(seq.camchain),
                         "--poses", str(slam / "camera_poses.csv"), "--models", str(seq.models),
                         "--objects", str(seq.objects), "--body-poses", str(slam), "-o", str(project),
                         "--quiet"]) == 0  # fmt: skip
    assert vispose_main(["export", str(project), "-o", str(out), "--quiet"]) == 0
    coco = json.loads(out.read_text())
    names = {im["id"]: im["file_name"] for im in coco["images"]}
    labels = {
        Path(names[a["image_id"]]).name: pose7_to_T(a["pose"]) for a in coco["annotations"] if a["instance_id"] == 1
    }
    moving = load_yaml(seq.ground_truth / "moving_body.yaml").value
    body_T_obj = pose7_to_T(moving["objects"][1]["body_T_obj"])
    true_cam = load_pose_csv(seq.camera_poses)
    truth = load_tum(seq.ground_truth / "trajectory_handle.tum")
    assert len(labels) >= 3 and set(labels) <= posed
    errors = {}
    for name, cam_T_obj in labels.items():
        want = invert_T(true_cam[name]) @ truth[int(Path(name).stem) * 10**9] @ body_T_obj
        errors[name] = (
            1e3 * float(np.linalg.norm(cam_T_obj[:3, 3] - want[:3, 3])),
            float(np.degrees(rotation_angle(cam_T_obj[:3, :3], want[:3, :3]))),
        )
    assert all(mm <= 2.0 and deg <= 0.5 for mm, deg in errors.values()), errors


@pytest.mark.parametrize("value", [("-1", "0.25"), ("1", "nan"), ("0", "0.25")])
def test_max_body_sigma_must_be_positive_or_both_zero(tmp_path: Path, capsys: Any, value: tuple[str, str]) -> None:
    import cv2
    from fuzz_loaders import TAGS_SEED
    from paths import ROOT

    from vispose.cli import main as vispose_main

    images = tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "000000.png"), np.zeros((48, 64), dtype=np.uint8))
    tags = tmp_path / "tags.yaml"
    tags.write_text(TAGS_SEED)
    camera = ROOT / "tests" / "data" / "calibrations" / "kalibr_camchain.yaml"
    argv = ["tagslam", "--images", str(images), "--camera", str(camera), "--tags", str(tags),
            "-o", str(tmp_path / "slam"), "--max-body-sigma", *value]  # fmt: skip
    assert vispose_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-body-sigma" in err[0] and "0 0 to keep every pose" in err[0], err
    assert not (tmp_path / "slam").exists()
