"""Refine in a project with an object mounted on a moving body (issue #27 follow-up, #26 §3).

On a ``uwhandles synth --moving-handle`` sequence with the true camera and body poses (the
body's pose left out in one frame): a static handle refines with the moving one as an occluder
at its per-frame pose (before, reading the mounted object's world pose stopped refine), and the
moving handle itself refines from 2 cm / 5 deg off its ``body_T_obj`` to within 2 mm / 1 deg
(the unknown is ``body_T_obj``; each frame's model pose ``world_T_body(frame) @ body_T_obj``),
with its label uncertainty (in the body's frame) saved, and the label the export composes from
it per frame within 2 sigma of the truth over perturbed starts.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from refine_fixtures import perturb, pose_error

from vispose.project import new_project, open_inputs
from vispose.project.refine import ProjectRefiner, RefineOptions
from vispose.project.refine.consistency import object_consistency
from vispose.project.store import body_poses_ref
from vispose.tagslam.tum import load_tum, save_tum

MOVING = 1  # the id synth gives the handle on the moving body
FRAMES = 12
NO_BODY_POSE = 3  # the frame whose body pose is left out


@pytest.fixture(scope="module")
def mounted(tmp_path_factory, headless_gl):
    import uwhandles.synth as synth

    root = tmp_path_factory.mktemp("mounted")
    seq = synth.generate(
        root / "seq", preset="tiny", frames=FRAMES, seed=5, scale=0.5, quiet=True, moving_handle=True, occluders=0
    )
    bodies = root / "bodies"
    bodies.mkdir()
    rows = load_tum(seq.ground_truth / "trajectory_handle.tum")
    save_tum(bodies / "trajectory_handle.tum", {ns: T for ns, T in rows.items() if ns != NO_BODY_POSE * 10**9})
    project = new_project(
        seq.images_dir,
        seq.camchain,
        seq.camera_poses,
        models=seq.models,
        objects=seq.objects,
        body_poses=bodies,
        name="mounted",
    )
    truth = {i.id: np.array(i.pose) for i in project.sorted_instances()}
    assert project.is_mounted(MOVING) and len(truth) >= 2
    return project, open_inputs(project, verify=False), truth, root


def _errors(inputs, project, oid, truth, T):
    e = pose_error(inputs, project.instance(oid).model, truth, T)
    return e[0], math.degrees(e[1])


@pytest.mark.gl
def test_static_object_refines_beside_a_mounted_one(mounted):
    base, inputs, truth, _root = mounted
    project = base.copy()
    static = next(i for i in sorted(truth) if i != MOVING)
    project.set_pose(static, perturb(truth[static], np.random.default_rng(1), 0.01, 3.0))
    start = _errors(inputs, project, static, truth[static], project.instance(static).pose)
    refiner = ProjectRefiner(project, inputs, RefineOptions(frames=4))
    try:
        res = refiner.refine(static)  # the moving handle occludes at its per-frame pose
        others = refiner.others_at(static, NO_BODY_POSE)
    finally:
        refiner.close()
    assert MOVING not in [o.id for o, _ in others]  # no body pose in that frame: absent there
    end = _errors(inputs, project, static, truth[static], res.world_T_obj)
    assert res.kept and end[0] < start[0] and end[1] < start[1], (start, end, res.check)


@pytest.mark.gl
def test_mounted_object_refines_its_body_T_obj(mounted):
    base, inputs, truth, _root = mounted
    project = base.copy()
    project.set_pose(MOVING, perturb(truth[MOVING], np.random.default_rng(2)))
    refiner = ProjectRefiner(project, inputs, RefineOptions())
    try:
        res = refiner.refine(MOVING)
        at_truth = object_consistency(refiner, MOVING, 4, truth[MOVING])
        off = object_consistency(refiner, MOVING, 4, perturb(truth[MOVING], np.random.default_rng(3), 0.05, 0.0))
    finally:
        refiner.close()
    assert inputs.sequence.frames[NO_BODY_POSE] not in res.frames
    assert "1 posed frames left out: body 'handle' has no pose there" in res.check
    t_mm, r_deg = _errors(inputs, project, MOVING, truth[MOVING], res.world_T_obj)
    assert res.kept and t_mm <= 2e-3 and r_deg <= 1.0, (t_mm, r_deg, res.check)
    # the consistency figure measures it at its per-frame pose: good at the truth, off 5 cm away
    assert at_truth.good and not off.good, (at_truth.text(), off.text())


@pytest.mark.gl
def test_gui_refine_of_a_mounted_object_is_one_undo_step(mounted):
    from vispose.gui.actions import Actions
    from vispose.gui.session import open_session
    from vispose.project import save_project

    base, inputs, truth, root = mounted
    project = base.copy()
    start = perturb(truth[MOVING], np.random.default_rng(4))
    project.set_pose(MOVING, start)
    save_project(project, root / "gui.vispose.json")
    session = open_session(root / "gui.vispose.json", autosave_delay=1.0)
    try:
        actions = Actions(session)
        actions.state.selected = MOVING
        res = actions.refine_selected(frames=6)
        body_T_obj = actions.project.instance(MOVING).body_T_obj
        t_mm, r_deg = _errors(inputs, project, MOVING, truth[MOVING], body_T_obj)
        assert res.kept and np.allclose(body_T_obj, res.world_T_obj, atol=1e-9), res.check
        assert t_mm <= 2e-3 and r_deg <= 1.0, (t_mm, r_deg)
        actions.undo()
        assert np.allclose(actions.project.instance(MOVING).body_T_obj, start, atol=1e-12)
    finally:
        session.close()


@pytest.mark.gl
def test_cli_refines_a_mounted_object_only_when_named(mounted, capsys):
    from vispose.cli import main as vispose_main
    from vispose.project import load_project, save_project

    base, inputs, truth, root = mounted
    project = base.copy()
    project.set_pose(MOVING, perturb(truth[MOVING], np.random.default_rng(5), 0.01, 3.0))
    path = root / "cli.vispose.json"
    save_project(project, path)
    assert vispose_main(["project", "refine", str(path), "--n-frames", "4", "-o", str(root / "all.vispose.json")]) == 0
    out = capsys.readouterr().out
    assert f"skipped 1 on a moving body (refine each with --object ID, which fits its body_T_obj): #{MOVING}" in out
    assert vispose_main(["project", "refine", str(path), "--object", str(MOVING), "--n-frames", "6"]) == 0
    out = capsys.readouterr().out
    assert "not given" not in out  # refine gives a mounted object's body_T_obj its sigma, saved with it
    line = next(ln for ln in out.splitlines() if "label uncertainty (edges):" in ln)
    assert " mm " in line and " deg" in line, line
    saved = load_project(path).instance(MOVING)
    assert saved.uncertainty is not None and saved.uncertainty.source == "edges"
    assert saved.uncertainty.sigma_t_m < 5e-3, saved.uncertainty.text()
    t_mm, r_deg = _errors(inputs, project, MOVING, truth[MOVING], saved.body_T_obj)
    assert t_mm <= 2e-3 and r_deg <= 1.0, (t_mm, r_deg, out)


@pytest.mark.gl
def test_refined_mounted_object_gets_an_honest_sigma(mounted, tmp_path):
    """Refine of a mounted object gives its body_T_obj a label uncertainty (in the body's
    frame, the cameras' body-frame covariances from the body's sigma file, as the click solve's),
    and the label the export composes from it per frame (:func:`mounted_label`) is honest: over
    perturbed starts the true error lies within 2 sigma in at least 90 % (3-D, along the ray,
    rotation) in a fitted frame and in the frame the body's pose was left out of the fit's
    choice. Without this refine gave a mounted object no sigma."""
    import json

    from vispose.cli import main as vispose_main
    from vispose.cli.project_sigma import refined_sigmas
    from vispose.project import save_project
    from vispose.project.bodies import load_body_poses, mounted_label
    from vispose.project.uncertainty import camera_covariance
    from vispose.tagslam.tum import save_sigmas
    from vispose.transforms import invert_T

    base, inputs, truth, root = mounted
    bodies = root / "bodies_sigma"  # under the project's root, as export wants
    bodies.mkdir(exist_ok=True)
    rows = load_tum(root / "bodies" / "trajectory_handle.tum")  # the fixture's: frame NO_BODY_POSE left out
    save_tum(bodies / "trajectory_handle.tum", rows)
    world_cov, cam_cov = camera_covariance(4e-4, 0.1), camera_covariance(2e-4, 0.05)
    save_sigmas(bodies / "trajectory_handle_sigma.csv", {ns: world_cov for ns in rows}, {ns: cam_cov for ns in rows})
    project = base.copy()
    project.inputs = replace(project.inputs, body_poses=body_poses_ref(bodies))
    read = load_body_poses(bodies, inputs.sequence.frames, limits=None)
    model = project.instance(MOVING).model
    lo, hi = np.asarray(inputs.model_info(model).load_mesh().bounds, dtype=np.float64)
    centre_obj = (lo + hi) / 2
    names = inputs.sequence.frames
    hits, n = np.zeros(3), 0
    refiner = ProjectRefiner(project, inputs, RefineOptions(frames=6))
    try:
        for seed in range(10, 20):
            project.set_pose(MOVING, perturb(truth[MOVING], np.random.default_rng(seed)))
            res = refiner.refine(MOVING)
            unc = refined_sigmas(refiner, [res], 6)[MOVING]
            assert not isinstance(unc, str), unc
            project.set_pose(MOVING, res.world_T_obj, unc)  # as project refine saves it
            assert unc.camera_sigmas and unc.source == "edges"
            for frame in (res.frames[0], next(f for f in names if f not in res.frames and f != names[NO_BODY_POSE])):
                world_T_body = project.world_T_body("handle", frame)
                label, relative = mounted_label(unc, world_T_body, read.cam_cov["handle"][frame], None)
                assert label is not None and relative
                cam_T_world = invert_T(inputs.poses_by_name()[frame])
                _, ray_sigma = label.in_camera(cam_T_world)
                c_est = world_T_body[:3, :3] @ (res.world_T_obj[:3, :3] @ centre_obj + res.world_T_obj[:3, 3])
                c_true = world_T_body[:3, :3] @ (truth[MOVING][:3, :3] @ centre_obj + truth[MOVING][:3, 3])
                centre_cam = cam_T_world[:3, :3] @ c_true + cam_T_world[:3, 3]
                ray = cam_T_world[:3, :3].T @ (centre_cam / np.linalg.norm(centre_cam))
                _t, rot = pose_error(inputs, model, truth[MOVING], res.world_T_obj)
                err = c_est - c_true
                hits += [
                    np.linalg.norm(err) <= 2 * label.sigma_t_m,
                    abs(float(err @ ray)) <= 2 * ray_sigma,
                    rot <= 2 * label.sigma_rot_rad,
                ]
                n += 1
    finally:
        refiner.close()
    print(f"within 2 sigma (3-D, ray, rotation) {hits.astype(int).tolist()} of {n}")
    assert np.all(hits >= 0.9 * n), (hits, n)
    # the export's pose_sigma of each frame is that label (the last start's)
    path, out = root / "sigma.vispose.json", tmp_path / "labels.json"
    save_project(project, path)
    assert vispose_main(["export", str(path), "-o", str(out)]) == 0
    coco = json.loads(out.read_text())
    by_image = {im["id"]: im["file_name"] for im in coco["images"]}
    exported = {by_image[a["image_id"]]: a["pose_sigma"] for a in coco["annotations"] if a["instance_id"] == MOVING}
    assert names[NO_BODY_POSE] not in exported and len(exported) >= FRAMES - 2, sorted(exported)
    for frame, got in exported.items():
        world_T_body = project.world_T_body("handle", frame)
        label, _ = mounted_label(unc, world_T_body, read.cam_cov["handle"][frame], None)
        assert label is not None and got is not None, frame
        want = label.annotation_fields(invert_T(inputs.poses_by_name()[frame]))
        for key in ("t_mm", "along_ray_mm", "rot_deg"):
            assert math.isclose(got[key], want[key], rel_tol=1e-3), (frame, key, got, want)
