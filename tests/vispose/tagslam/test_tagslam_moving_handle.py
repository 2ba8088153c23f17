"""The image-folder front-end with a moving body (issue #26 §3): ``uwhandles synth
--moving-handle`` makes a sequence whose handle carries its own tag board and its tags file in
TagSLAM's bodies layout puts the static tags on ``map`` and the board on the moving body
``handle`` (its stickers' ``body_T_tag`` from the generator's moving_body.yaml: a board's layout
is known by design), ``OUT/tags_moving.yaml``; ``vispose tagslam IMAGES`` writes ``trajectory_handle.tum`` from the solve."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from vispose.keyed import load_yaml
from vispose.tagslam.tum import load_tum
from vispose.transforms import invert_T, pose7_to_T, rotation_angle


@pytest.mark.gl
def test_moving_handle_trajectory_from_the_solve_within_2mm_half_degree(headless_gl, tmp_path: Path) -> None:
    import uwhandles.synth as synth
    from vispose.tagslam.api import run_tagslam

    seq = synth.generate(
        tmp_path / "seq", preset="tiny", frames=8, seed=0, scale=1.0, quiet=True, moving_handle=True
    )  # full resolution: the 2-inch stickers 10-20 px wide
    tags = seq.out_dir / "tags_moving.yaml"  # the generator's tag SLAM input with the board on its body
    slam = tmp_path / "slam"
    run = run_tagslam(seq.images_dir, seq.camchain, tags, slam)
    ours = load_tum(slam / "trajectory_handle.tum")
    assert f"moving body handle: posed in {len(ours)} of 8 frames" in run.summary()
    truth = load_tum(seq.ground_truth / "trajectory_handle.tum")
    assert len(ours) >= 6 and set(ours) <= set(truth)
    pos = np.array([np.linalg.norm(T[:3, 3] - truth[s][:3, 3]) for s, T in ours.items()])
    ang = np.array([rotation_angle(T[:3, :3], truth[s][:3, :3]) for s, T in ours.items()])
    assert np.median(pos) <= 2e-3 and np.degrees(np.median(ang)) <= 0.5, (np.median(pos), np.degrees(np.median(ang)))
    # each pose's covariance (body frame, rotation first): the true error within 2 sigma on >= 90 %
    covs = run.graph.body_cov["handle"]
    assert sorted(covs) == sorted(run.graph.world_T_body["handle"])
    sig_pos = np.array([np.sqrt(np.trace(covs[s // 10**9][3:, 3:])) for s in ours])
    sig_rot = np.array([np.sqrt(np.trace(covs[s // 10**9][:3, :3])) for s in ours])
    assert np.mean(pos <= 2 * sig_pos) >= 0.9 and np.mean(ang <= 2 * sig_rot) >= 0.9, (pos, sig_pos, ang, sig_rot)
    # end to end: the solved trajectory -> project new --body-poses -> export: the handle's
    # per-frame labels within 2 mm / 0.5 deg (median) of the true cam_T_obj
    _export_matches_truth(seq, slam, tmp_path)


def _export_matches_truth(seq: Any, slam: Path, tmp_path: Path) -> None:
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
    assert len(labels) >= 6
    pos, ang = [], []
    for name, cam_T_obj in labels.items():
        want = invert_T(true_cam[name]) @ truth[int(Path(name).stem) * 10**9] @ body_T_obj
        pos.append(np.linalg.norm(cam_T_obj[:3, 3] - want[:3, 3]))
        ang.append(np.degrees(rotation_angle(cam_T_obj[:3, :3], want[:3, :3])))
    assert np.median(pos) <= 2e-3 and np.median(ang) <= 0.5, (pos, ang)
