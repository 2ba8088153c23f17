"""Objects mounted on moving bodies (issue #26 §3): the objects file's ``body`` / ``body_T_obj``,
``project new --body-poses`` (tag SLAM's ``trajectory_<body>.tum``), the one per-frame rule
``AnnotationProject.world_T_obj(id, frame)``, and end to end: ``uwhandles synth --moving-handle``
-> ``vispose tagslam`` (camera poses) and the true trajectory -> ``project new --body-poses`` ->
``export``: every label of the moving handle within 2 mm / 0.5 deg of its ground truth, and a frame
without a body pose counted (the solved trajectory: ``test_tagslam_moving_handle.py``)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from vispose.errors import VisposeError
from vispose.project import AnnotationProject, load_objects_yaml
from vispose.project.bodies import load_body_poses, stamp_rules
from vispose.project.model import InputRef, ProjectInputs
from vispose.project.schema import project_from_dict, project_to_dict
from vispose.tagslam.tum import load_tum, save_tum
from vispose.transforms import invert_T, make_T, pose7_to_T, rotation_angle, rotvec_to_matrix

FRAMES = [f"{i:06d}.png" for i in range(4)]


def _traj(i: int) -> np.ndarray:
    return make_T(rotvec_to_matrix([0.0, 0.0, 0.2 * i]), [0.1 * i, 0.0, 0.5])


def _folder(tmp_path: Path, skip: int | None = None) -> Path:
    d = tmp_path / "slam"
    d.mkdir()
    save_tum(d / "trajectory_arm.tum", {i * 1_000_000_000: _traj(i) for i in range(4) if i != skip})
    return d


def _project(body_poses: dict) -> AnnotationProject:
    ref = InputRef(Path("/x"), "0")
    p = AnnotationProject(inputs=ProjectInputs(ref, ref, ref))
    p.body_poses = body_poses
    return p


def test_frame_stamps_by_name_or_index():
    assert stamp_rules(["000000.png", "000012.png"])[0] == ("file name", [0, 12_000_000_000])
    assert stamp_rules(["1530733607.618506167.png"])[0][1] == [1530733607_618506167]
    assert stamp_rules(["1530733607618506167.png"])[0][1] == [1530733607618506167]  # ROS: nanoseconds
    assert stamp_rules(["a.png", "b.png"]) == [
        ("frame index", [0, 1_000_000_000]),
        ("frame index in nanoseconds", [0, 1]),
    ]


@pytest.mark.parametrize("unit", [1_000_000_000, 1])
def test_trajectory_stamped_by_frame_index_in_seconds_or_nanoseconds(tmp_path, unit):
    d = tmp_path / "slam"
    d.mkdir()
    names = ["left.png", "mid.png", "right.png"]  # stems are no stamps: frames go by index
    save_tum(d / "trajectory_arm.tum", {i * unit: _traj(i) for i in (1, 2)})
    read = load_body_poses(d, names)
    assert sorted(read.poses["arm"]) == ["mid.png", "right.png"] and read.missing["arm"] == 1
    assert np.allclose(read.poses["arm"]["right.png"], _traj(2), atol=1e-8)
    assert read.rule["arm"] == ("frame index" if unit > 1 else "frame index in nanoseconds")


def test_body_poses_per_frame_and_missing_counted(tmp_path):
    read = load_body_poses(_folder(tmp_path, skip=2), FRAMES)
    assert sorted(read.poses["arm"]) == ["000000.png", "000001.png", "000003.png"]
    assert read.missing["arm"] == 1 and read.unmatched["arm"] == 0
    assert np.allclose(read.poses["arm"]["000003.png"], _traj(3), atol=1e-8)
    assert "no pose in 1" in read.summary()[0]


def test_trajectory_matching_no_frame_is_an_error(tmp_path):
    d = tmp_path / "slam"
    d.mkdir()
    save_tum(d / "trajectory_arm.tum", {500_000_000: _traj(0)})
    with pytest.raises(VisposeError, match="none of the 1 stamps"):
        load_body_poses(d, FRAMES)
    (d / "trajectory_arm.tum").write_text("0.0 0 0 0 nan 0 0 1\n")
    with pytest.raises(VisposeError, match="NaN"):
        load_body_poses(d, FRAMES)
    with pytest.raises(VisposeError, match="no trajectory_"):
        load_body_poses(tmp_path, FRAMES)


def test_world_T_obj_is_the_body_pose_times_body_T_obj_and_moves_edit_body_T_obj():
    p = _project({"arm": {f: _traj(i) for i, f in enumerate(FRAMES) if i != 2}})
    body_T_obj = make_T(rotvec_to_matrix([0.3, 0.0, 0.0]), [0.0, 0.05, 0.0])
    inst = p.add_instance("umichhandle", body="arm", body_T_obj=body_T_obj)
    static = p.add_instance("soihandle", make_T(np.eye(3), [1.0, 2.0, 3.0]))
    assert np.allclose(p.world_T_obj(inst.id, "000001.png"), _traj(1) @ body_T_obj)
    assert p.world_T_obj(inst.id, "000002.png") is None  # no body pose there: no label, never a stale one
    assert np.array_equal(p.world_T_obj(static.id, "000002.png"), static.pose)
    with pytest.raises(VisposeError, match="per frame"):
        _ = p.instance(inst.id).world_T_obj  # a caller not routed through the rule fails loudly
    # a move seen in frame 3 edits body_T_obj once: every frame follows
    moved = make_T(np.eye(3), [0.2, 0.1, 0.4])
    p.set_world_T_obj(inst.id, moved, frame="000003.png")
    assert np.allclose(p.world_T_obj(inst.id, "000003.png"), moved)
    assert np.allclose(p.world_T_obj(inst.id, "000001.png"), _traj(1) @ invert_T(_traj(3)) @ moved)
    with pytest.raises(VisposeError, match="needs its frame"):
        p.set_world_T_obj(inst.id, moved)
    with pytest.raises(VisposeError, match="no pose of body"):
        p.set_world_T_obj(inst.id, moved, frame="000002.png")
    p.set_pose(inst.id, body_T_obj)  # undo restores the stored pose bit for bit
    assert np.array_equal(p.instance(inst.id).body_T_obj, body_T_obj)
    copy = p.duplicate_instance(inst.id)
    assert copy.body == "arm"
    # the project file keeps both forms and the body poses
    back = project_from_dict(json.loads(json.dumps(project_to_dict(p))))
    assert back.instance(inst.id) == p.instance(inst.id) and back.instance(static.id) == p.instance(static.id)
    assert np.allclose(back.world_T_obj(inst.id, "000001.png"), p.world_T_obj(inst.id, "000001.png"))
    with pytest.raises(VisposeError, match="unknown body"):
        p.add_instance("umichhandle", body="crane")


@pytest.mark.parametrize(
    ("entry", "message"),
    [
        ("world_T_obj: [0, 0, 0, 1, 0, 0, 0]\n    body: arm\n    body_T_obj: [0, 0, 0, 1, 0, 0, 0]", "not both"),
        ("body: arm", "body_T_obj"),
        ("body_T_obj: [0, 0, 0, 1, 0, 0, 0]", "without a body"),
        ("name: x", "world_T_obj"),
        ("body: crane\n    body_T_obj: [0, 0, 0, 1, 0, 0, 0]", "unknown moving body 'crane'"),
        ("body: arm\n    body_T_obj: [0, 0, 0, .nan, 0, 0, 0]", "NaN"),
        ("body: arm\n    body_T_obj: [0, 0, 0, 2, 0, 0, 0]", "quaternion"),
    ],
)
def test_objects_file_errors_name_the_file_and_line(tmp_path, entry, message):
    f = tmp_path / "objects.yaml"
    f.write_text(f"objects:\n  - id: 1\n    model: umichhandle\n    {entry}\n")
    with pytest.raises(VisposeError, match=message) as err:
        load_objects_yaml(f, {"arm"})
    assert "objects.yaml:" in str(err.value) and "\n" not in str(err.value)


def test_objects_file_reads_both_forms(tmp_path):
    f = tmp_path / "objects.yaml"
    f.write_text(
        "objects:\n  - {id: 1, model: a, body: arm, body_T_obj: [0, 0, 0.1, 1, 0, 0, 0]}\n"
        "  - {id: 2, model: b, world_T_obj: [1, 0, 0, 1, 0, 0, 0]}\n"
    )
    a, b = load_objects_yaml(f, {"arm"})
    assert a["body"] == "arm" and np.allclose(a["body_T_obj"][:3, 3], [0, 0, 0.1]) and "world_T_obj" not in a
    assert "body" not in b and np.allclose(b["world_T_obj"][:3, 3], [1, 0, 0])


# ------------------------------------------------------------------ end to end (EGL rendering)


FRAMES6 = [f"{i:06d}.png" for i in range(6)]


def _errors(T: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    return float(np.linalg.norm(T[:3, 3] - truth[:3, 3])), math.degrees(rotation_angle(T[:3, :3], truth[:3, :3]))


def _project_new(seq, poses: Path, bodies: Path, project: Path, *extra: str) -> int:
    from vispose.cli import main as vispose_main

    return vispose_main(["project", "new", "--images", str(seq.images_dir), "--camera", str(seq.camchain),
                         "--poses", str(poses), "--models", str(seq.models), "--objects", str(seq.objects),
                         "--body-poses", str(bodies), "-o", str(project), *extra])  # fmt: skip


def _moving_labels(coco: dict) -> dict[int, np.ndarray]:
    images = {im["id"]: im["file_name"] for im in coco["images"]}
    return {
        int(Path(images[a["image_id"]]).stem): pose7_to_T(a["pose"])
        for a in coco["annotations"]
        if a["instance_id"] == 1
    }


@pytest.mark.gl
def test_moving_handle_sequence_exports_per_frame_poses_within_2mm_half_degree(headless_gl, tmp_path):
    import uwhandles.synth as synth
    from vispose.cli import main as vispose_main
    from vispose.poses import load_pose_csv

    seq = synth.generate(tmp_path / "seq", preset="tiny", frames=6, seed=0, quiet=True, moving_handle=True)
    gt = seq.ground_truth
    slam = tmp_path / "slam"
    assert vispose_main(["tagslam", "--images", str(seq.images_dir), "--camera", str(seq.camchain),
                         "--tags", str(seq.tags), "-o", str(slam), "--quiet"]) == 0  # fmt: skip
    # the body poses are the ground-truth trajectory as TUM (the file tag SLAM writes), so that
    # this checks the export's rule alone; the solved trajectory end to end, with its weak poses
    # dropped: tests/vispose/tagslam/test_tagslam_moving_handle.py
    bodies = tmp_path / "bodies"
    bodies.mkdir()
    rows = load_tum(gt / "trajectory_handle.tum")
    save_tum(bodies / "trajectory_handle.tum", {ns: T for ns, T in rows.items() if ns != 4_000_000_000})
    moving = synth_body_T_obj(gt)
    true_cam = load_pose_csv(seq.camera_poses)
    for poses in (seq.camera_poses, slam / "camera_poses.csv"):
        project = tmp_path / f"{poses.parent.name}.vispose.json"
        assert _project_new(seq, poses, bodies, project, "--quiet") == 0
        out = tmp_path / f"{poses.parent.name}.json"
        bop = tmp_path / f"{poses.parent.name}_bop"
        assert vispose_main(["export", str(project), "-o", str(out), "--bop", str(bop), "--quiet"]) == 0
        labels = _moving_labels(json.loads(out.read_text()))
        scene_gt = json.loads((bop / "train" / "000000" / "scene_gt.json").read_text())
        bop_labels = {int(k): [g for g in v if g["instance_id"] == 1] for k, v in scene_gt.items()}
        for i, T in labels.items():  # BOP holds the same per-frame pose (mm)
            (g,) = bop_labels[i]
            assert np.allclose(np.reshape(g["cam_R_m2c"], (3, 3)), T[:3, :3], atol=1e-6)
            assert np.allclose(np.asarray(g["cam_t_m2c"]) / 1e3, T[:3, 3], atol=1e-6)
        assert bop_labels[4] == []
        assert sorted(labels) == [0, 1, 2, 3, 5]  # frame 4 has no body pose: no label
        cams = load_pose_csv(poses)
        for i, T in labels.items():
            # exactly the rule: the frame's camera pose, the body's pose in that frame, body_T_obj
            rule = invert_T(cams[FRAMES6[i]]) @ rows[i * 1_000_000_000] @ moving
            assert np.allclose(T, rule, atol=2e-6), i
        if poses == seq.camera_poses:  # against the ground truth: 2 mm / 0.5 deg
            true_labels = labels
            errors = [
                _errors(T, invert_T(true_cam[FRAMES6[i]]) @ rows[i * 1_000_000_000] @ moving) for i, T in labels.items()
            ]
            assert max(e[0] for e in errors) <= 2e-3 and max(e[1] for e in errors) <= 0.5, errors
    # the handle really moved: frame 0's body pose carried to frame 3 is centimetres off
    stale = invert_T(true_cam[FRAMES6[3]]) @ rows[0] @ moving
    assert _errors(true_labels[3], stale)[0] > 0.05


def synth_body_T_obj(gt: Path) -> np.ndarray:
    import yaml

    doc = yaml.safe_load((gt / "moving_body.yaml").read_text())
    return pose7_to_T(doc["objects"][1]["body_T_obj"])


@pytest.mark.gl
def test_export_counts_frames_without_a_body_pose(headless_gl, tmp_path, capsys):
    import uwhandles.synth as synth
    from vispose.cli import main as vispose_main

    seq = synth.generate(tmp_path / "seq", preset="tiny", frames=3, seed=1, quiet=True, moving_handle=True)
    bodies = tmp_path / "bodies"
    bodies.mkdir()
    rows = load_tum(seq.ground_truth / "trajectory_handle.tum")
    save_tum(bodies / "trajectory_handle.tum", {ns: T for ns, T in rows.items() if ns != 1_000_000_000})
    project = tmp_path / "p.vispose.json"
    assert vispose_main(["project", "new", "--images", str(seq.images_dir), "--camera", str(seq.camchain),
                         "--poses", str(seq.camera_poses), "--models", str(seq.models), "--objects",
                         str(seq.objects), "--body-poses", str(bodies), "-o", str(project)]) == 0  # fmt: skip
    assert "body handle: posed in 2 frames, no pose in 1" in capsys.readouterr().err
    assert vispose_main(["export", str(project), "-o", str(tmp_path / "a.json")]) == 0
    assert "1 on a moving body with no pose in that frame" in capsys.readouterr().err


def test_changed_trajectory_is_noticed_and_rehash_reads_it_again(tmp_path):
    from gui_fixtures import make_sequence

    from vispose.project import load_project, new_project, rehash_inputs, save_project

    seq = make_sequence(tmp_path, n_frames=4, size=(96, 80), with_project=False)
    bodies = _folder(tmp_path, skip=2)
    project = new_project(seq.images, seq.camchain, seq.poses, body_poses=bodies)
    inst = project.add_instance("umichhandle", body="arm", body_T_obj=np.eye(4))
    save_project(project, seq.project)
    assert load_project(seq.project).world_T_obj(inst.id, "000002.png") is None
    save_tum(bodies / "trajectory_arm.tum", {i * 1_000_000_000: _traj(i) for i in range(4)})  # re-solved
    with pytest.raises(VisposeError, match="body_poses changed"):
        load_project(seq.project)
    loaded = load_project(seq.project, verify="skip")
    assert rehash_inputs(loaded) == ["body_poses"]
    assert np.allclose(loaded.world_T_obj(inst.id, "000002.png"), _traj(2), atol=1e-8)
    (bodies / "trajectory_arm.tum").rename(bodies / "trajectory_crane.tum")
    with pytest.raises(VisposeError, match="mounted on body 'arm', which has no trajectory now"):
        rehash_inputs(loaded)


# ------------------------------------------------------------------ the rule for weakly held poses


def _iso(pos_m: float, rot_deg: float) -> np.ndarray:
    from vispose.project.uncertainty import camera_covariance

    cov = camera_covariance(pos_m, rot_deg)
    assert cov is not None
    return cov


def _sigma_folder(tmp_path: Path, with_cam: bool = True) -> Path:
    """Frames 0-3 posed; seen from the camera frame 1 held at 1.5 mm, frame 2 at 0.4 deg, frame
    3 without a camera-relative sigma (carried without being seen); world sigmas all 3 mm."""
    from vispose.tagslam.tum import save_sigmas

    tmp_path.mkdir(parents=True, exist_ok=True)
    d = _folder(tmp_path)
    world = {i * 10**9: _iso(3e-3, 0.5) for i in range(4)}
    cam = {0: _iso(0.4e-3, 0.1), 10**9: _iso(1.5e-3, 0.1), 2 * 10**9: _iso(0.4e-3, 0.4)}
    save_sigmas(d / "trajectory_arm_sigma.csv", world, cam if with_cam else None)
    return d


def test_project_drops_the_poses_held_worse_than_the_limit_seen_from_the_camera(tmp_path):
    from vispose.project.bodies import MAX_BODY_SIGMAS

    read = load_body_poses(_sigma_folder(tmp_path), FRAMES)
    assert sorted(read.poses["arm"]) == ["000000.png"]  # the rule on the sigmas seen from the camera
    assert sorted(read.dropped["arm"]) == ["000001.png", "000002.png", "000003.png"]
    assert math.isclose(read.dropped["arm"]["000001.png"][0], 1.5e-3, rel_tol=1e-5)
    assert math.isnan(read.dropped["arm"]["000003.png"][0])  # no sigma seen from the camera: dropped
    (line,) = read.summary()
    assert "posed in 1 frames, no pose in 3" in line
    assert "3 dropped as held worse than 1 mm / 0.25 deg (1 sigma seen from the camera; --max-body-sigma)" in line
    assert "000001.png (1.50 mm, 0.10 deg), 000002.png (0.40 mm, 0.40 deg), 000003.png (no sigma)" in line
    assert sorted(read.cam_cov["arm"]) == ["000000.png", "000001.png", "000002.png"]
    # a looser limit keeps frame 1; 0 0 (None) keeps every pose, said so
    loose = load_body_poses(_sigma_folder(tmp_path / "b"), FRAMES, (2e-3, math.radians(0.25)))
    assert sorted(loose.poses["arm"]) == ["000000.png", "000001.png"]
    every = load_body_poses(_sigma_folder(tmp_path / "c"), FRAMES, None)
    assert len(every.poses["arm"]) == 4 and "every pose kept" in every.summary()[0]
    assert MAX_BODY_SIGMAS == (1e-3, math.radians(0.25))


def test_an_older_sigma_file_is_judged_by_its_world_sigmas_said_so(tmp_path):
    read = load_body_poses(_sigma_folder(tmp_path, with_cam=False), FRAMES)
    assert read.poses["arm"] == {} and "arm" not in read.cam_cov  # 3 mm world sigmas: all dropped
    assert "1 sigma of the world pose: the sigma file has no cam_position_sigma_m column" in read.summary()[0]
    (tmp_path / "b").mkdir()
    bare = load_body_poses(_folder(tmp_path / "b"), FRAMES)  # no sigma file: nothing judged, said so
    assert len(bare.poses["arm"]) == 4 and "no trajectory_arm_sigma.csv: its poses kept unjudged" in bare.summary()[0]
    from vispose.tagslam.tum import save_sigmas

    save_sigmas(tmp_path / "b" / "slam" / "trajectory_arm_sigma.csv", {}, {})  # tag SLAM --no-covariances
    empty = load_body_poses(tmp_path / "b" / "slam", FRAMES)
    assert len(empty.poses["arm"]) == 4 and "has no sigma of any posed frame" in empty.summary()[0]


def test_project_new_max_body_sigma_drops_names_and_keeps_the_rule_for_rehash(tmp_path, capsys):
    from gui_fixtures import make_sequence

    from vispose.cli import main as vispose_main
    from vispose.project import load_project, rehash_inputs
    from vispose.tagslam.tum import save_sigmas

    seq = make_sequence(tmp_path, n_frames=4, size=(96, 80), with_project=False)
    bodies = _sigma_folder(tmp_path)
    argv = ["project", "new", "--images", str(seq.images), "--camera", str(seq.camchain), "--poses",
            str(seq.poses), "--body-poses", str(bodies), "-o", str(seq.project)]  # fmt: skip
    assert vispose_main([*argv, "--max-body-sigma", "2", "0.3"]) == 0
    said = capsys.readouterr().err
    assert "2 dropped as held worse than 2 mm / 0.3 deg" in said and "000002.png (0.40 mm, 0.40 deg)" in said, said
    project = load_project(seq.project)
    assert sorted(project.body_poses["arm"]) == ["000000.png", "000001.png"]
    assert project.inputs.max_body_sigma == pytest.approx((2e-3, math.radians(0.3)))
    assert vispose_main(["project", "info", str(seq.project), "--no-consistency"]) == 0
    assert "[poses held worse than 2 mm / 0.3 deg dropped]" in capsys.readouterr().out
    # tag SLAM run again: rehash reads the trajectories by the project's own rule
    save_sigmas(bodies / "trajectory_arm_sigma.csv", {}, {i * 10**9: _iso(1.8e-3, 0.1) for i in range(4)})
    loaded = load_project(seq.project, verify="skip")
    assert rehash_inputs(loaded) == ["body_poses"]
    assert len(loaded.body_poses["arm"]) == 4  # 1.8 mm: inside 2 mm (the default 1 mm would drop them all)
    assert vispose_main([*argv, "--force", "--max-body-sigma", "0", "0"]) == 0
    assert (
        len(load_project(seq.project).body_poses["arm"]) == 4
        and load_project(seq.project).inputs.max_body_sigma is None
    )


@pytest.mark.parametrize("value", [("-1", "0.25"), ("1", "nan"), ("0", "0.25")])
def test_max_body_sigma_must_be_positive_or_both_zero(tmp_path, capsys, value):
    from gui_fixtures import make_sequence

    from vispose.cli import main as vispose_main

    seq = make_sequence(tmp_path, n_frames=2, size=(96, 80), with_project=False)
    argv = ["project", "new", "--images", str(seq.images), "--camera", str(seq.camchain), "--poses",
            str(seq.poses), "--body-poses", str(_folder(tmp_path)), "-o", str(seq.project),
            "--max-body-sigma", *value]  # fmt: skip
    assert vispose_main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-body-sigma" in err[0] and "0 0 to keep every pose" in err[0], err
    assert not seq.project.exists()
