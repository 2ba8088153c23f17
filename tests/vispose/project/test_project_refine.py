"""Multi-frame refinement (vispose.project.refine, ``vispose project refine``; issue 19, item 3).

Measured on a generated synthetic sequence (seed ``TEST_SEED``, used by no other test), with the
true camera poses: objects started 2 cm and 5 degrees off their truth end within 2 mm and 0.5
degrees (median; rotations reduced by each model's symmetry) and every one ends better than it
started; objects started at their truth stay within 0.5 mm. The bench (bench/refine_bench.py)
reports the same over the seeds of ``REFINE_SEEDS`` with timings.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from refine_fixtures import TEST_SEED, generate, perturb, pose_error, truth_project

from vispose.project import load_project, save_project
from vispose.project.refine import ProjectRefiner, RefineOptions, choose_frames


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("refine"), TEST_SEED, frames=24)


@pytest.mark.slow
def test_refine_from_two_centimetres_and_five_degrees_off(sequence):
    project, inputs, truth = truth_project(sequence)
    rng = np.random.default_rng(TEST_SEED)
    for oid, T in truth.items():
        project.set_world_T_obj(oid, perturb(T, rng))
    refiner = ProjectRefiner(project, inputs, RefineOptions())
    ends = []
    try:
        for oid, T_true in truth.items():
            model = project.instance(oid).model
            start = np.array(project.instance(oid).world_T_obj)
            res = refiner.refine(oid)
            assert len(res.frames) == 8 and res.score_px <= res.score_before_px
            e0 = pose_error(inputs, model, T_true, start)
            e1 = pose_error(inputs, model, T_true, res.world_T_obj)
            assert e1[0] < e0[0] and e1[1] < e0[1], (oid, e0, e1)  # every object better than its start
            ends.append(e1)
        assert float(np.median([e[0] for e in ends])) <= 2e-3
        assert math.degrees(float(np.median([e[1] for e in ends]))) <= 0.5
        for oid, T_true in truth.items():  # started at the truth, nothing moves more than 0.5 mm
            project.set_world_T_obj(oid, T_true)
        for oid, T_true in truth.items():
            res = refiner.refine(oid)
            assert np.linalg.norm(res.world_T_obj[:3, 3] - T_true[:3, 3]) <= 5e-4
    finally:
        refiner.close()


def test_frames_are_spread_and_the_object_in_view():
    from vispose.camera import KannalaBrandt
    from vispose.transforms import make_T

    cam = KannalaBrandt.create(200, 160, 60, 60, 99.5, 79.5, (0.0, 0.0, 0.0, 0.0))
    poses = [make_T(np.eye(3), [0.002 * i, 0.0, -0.5 - (0.3 if i % 5 == 0 else 0.0)]) for i in range(40)]
    poses[7] = None
    pts = np.random.default_rng(0).normal(scale=0.03, size=(50, 3))
    chosen = choose_frames(cam, poses, [i for i in range(40) if poses[i] is not None], np.eye(4), pts, 8)
    assert len(chosen) == 8 and chosen == sorted(chosen) and 7 not in chosen
    assert chosen[0] < 5 and chosen[-1] > 34  # spread over the sequence
    assert not any(i % 5 == 0 for i in chosen)  # the near frames show it larger: those win their span


@pytest.mark.slow
def test_cli_refine_prints_changes_and_scores(sequence):
    project, _, truth = truth_project(sequence)
    rng = np.random.default_rng(TEST_SEED + 1)
    project.set_world_T_obj(1, perturb(truth[1], rng, 0.01, 2.0))
    path = sequence / "p.vispose.json"
    save_project(project, path)
    r = subprocess.run(
        [sys.executable, "-m", "vispose", "project", "refine", str(path), "--object", "1", "--n-frames", "4"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "moved" in r.stdout and "per frame (px)" in r.stdout
    assert r.stdout.split("per frame (px):")[1].splitlines()[0].count(".png") == 4
    assert "label uncertainty (edges): 1-sigma" in r.stdout  # the refined pose's, saved with it
    after = load_project(path, verify="skip").instance(1).world_T_obj
    assert np.linalg.norm(after[:3, 3] - truth[1][:3, 3]) < np.linalg.norm(
        project.instance(1).world_T_obj[:3, 3] - truth[1][:3, 3]
    )
    r = subprocess.run(
        [sys.executable, "-m", "vispose", "project", "refine", str(path), "--n-frames", "0"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "--n-frames" in r.stderr and "Traceback" not in r.stderr
    r = subprocess.run([sys.executable, "-m", "vispose", "project", "info", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stdout.splitlines() if ln.strip().startswith("#")]
    assert len(lines) == 3 and all("consistency" in ln and " px" in ln for ln in lines)


@pytest.mark.slow
def test_consistency_figure_shows_a_depth_error(sequence):
    """An object moved 4 cm along one frame's viewing ray still fits that frame, but not the
    others: its consistency figure (the outline's offset from the edges over spread frames) grows."""
    from vispose.gui.actions import Actions
    from vispose.gui.session import open_session

    project, inputs, truth = truth_project(sequence)
    path = sequence / "depth.vispose.json"
    save_project(project, path)
    session = open_session(path)
    try:
        app = Actions(session)
        good = app.measure_consistency(1)
        i = ProjectRefiner(project, inputs).frames_for(1, 6)[0]
        T_cam = inputs.world_T_cam[i]
        T = np.array(truth[1])
        ray = T[:3, 3] - T_cam[:3, 3]
        T[:3, 3] += 0.04 * ray / np.linalg.norm(ray)
        app.set_pose(1, T)
        bad = app.measure_consistency(1)
        assert good is not None and bad is not None, (good, bad)
        assert bad.mean_offset_px > good.mean_offset_px + 1.0, (good.text(), bad.text())
        assert good.good and not bad.good
        assert app.state.consistency[1].figure is bad
    finally:
        session.close()


@pytest.mark.slow
def test_descending_from_the_truth_stays_there_on_flat_images(sequence):
    """Images painted from the true visible masks (flat colours: no shading, no water) show each
    object's edges exactly at its silhouette, so the outline fit started at the truth must stay
    there: the outline points lie on the rendered silhouette (sub-pixel), the coarse level's
    crops are scaled by exactly their factor. Measured on this sequence: 0.04-0.06 mm and
    0.02-0.03 degrees; with the constant 0.25 px shift of the boundary pixels' centres (the
    fitted edge offsets absorbing what they can) 0.06-0.13 mm and 0.05-0.08 degrees."""
    import cv2

    from vispose.project.refine.levels import descend

    colours = np.array([[60, 70, 50], [40, 60, 200], [200, 80, 40], [60, 190, 220]], np.uint8)
    project, inputs, truth = truth_project(sequence)
    masks = sequence / "ground_truth" / "masks"

    def flat(i: int) -> np.ndarray:
        m = cv2.imread(str(masks / f"{inputs.sequence.frames[i].rsplit('.', 1)[0]}.png"), cv2.IMREAD_UNCHANGED)
        return colours[np.clip(m, 0, len(colours) - 1)]

    refiner = ProjectRefiner(project, inputs, RefineOptions(regions=False), read_frame=flat)
    try:
        for oid, T in truth.items():
            problem = refiner._problem(oid, refiner.frames_for(oid), [T])
            e = pose_error(inputs, project.instance(oid).model, T, descend(problem, T))
            assert e[0] <= 1e-4 and math.degrees(e[1]) <= 0.05, (oid, e[0], math.degrees(e[1]))
    finally:
        refiner.close()
