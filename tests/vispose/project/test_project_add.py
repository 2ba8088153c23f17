"""Adding objects headless and checking every automatic pose change (issue 27).

On a generated synthetic sequence (seed ``PLACE_TEST_SEED``, used by no other test) with its true
camera poses and tag map: a click on a T-handle's footprint, ``project place --model --click``
(Add at click with the coarse orientation search) and ``project refine`` end within 3 mm and 1
degree of the truth; the annotator's Add at click turns it the same way; Refine started 30
degrees off either ends within 1 degree or is reverted with its reason, never kept while its
ADD-S got worse; the acceptance test reverts poses that fit only their own frames (or gain far more there than
on held-out frames) or sink below the plate they stand on. bench/place_bench.py measures the first over more seeds.
"""

from __future__ import annotations

import math
import re
import subprocess
import sys

import numpy as np
import pytest
from place_fixtures import PLACE_TEST_SEED, base_click, tag_map_project, turned_about_up
from refine_fixtures import adds_m, generate, pose_error

from vispose.project import load_project
from vispose.project.refine import ProjectRefiner, RefineOptions
from vispose.project.refine.accept import check_change
from vispose.project.refine.coarse import Support, candidate_poses, yaw_turns


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("add"), PLACE_TEST_SEED, frames=24)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "vispose", *args], capture_output=True, text=True)


def test_yaw_turns_follow_the_symmetry_and_candidates_stand_on_the_plane():
    import trimesh

    from vispose.models import Symmetry

    up = np.array([0.0, 1.0, 0.0])
    assert yaw_turns(Symmetry(continuous=(up,)), up, 36) == [0.0]  # a cylinder about its up axis
    half = (np.eye(3), np.diag([-1.0, 1.0, -1.0]))  # a T-handle: half a turn about its post
    turns = yaw_turns(Symmetry(discrete=half), up, 36)
    assert len(turns) == 18 and max(turns) < math.pi
    assert len(yaw_turns(Symmetry(), up, 36)) == 36
    mesh = trimesh.creation.box((0.02, 0.2, 0.04))
    support = Support(np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    poses = candidate_poses(mesh, up, support, 12, n_stable=2)
    assert {r for r, _, _ in poses} >= {"upright", "resting pose 1"}
    for rest, _yaw, T in poses:
        v = np.asarray(mesh.vertices) @ T[:3, :3].T + T[:3, 3]
        assert abs(v[:, 2].min() - 0.3) < 1e-9  # the lowest point on the plane
        foot = v[v[:, 2] <= v[:, 2].min() + 1e-3].mean(axis=0)
        assert np.allclose(foot[:2], [0.1, 0.2], atol=1e-9)  # the footprint's centre on the point
        if rest == "upright":
            assert np.allclose(T[:3, :3] @ up, [0.0, 0.0, 1.0])


def test_place_needs_object_or_model_and_a_good_click(sequence):
    _, _, _, path = tag_map_project(sequence)
    r = _cli("project", "place", str(path), "--click", "000001.png,10,10")
    assert r.returncode == 2 and "--model" in r.stderr and "Traceback" not in r.stderr
    r = _cli("project", "place", str(path), "--model", "umichhandle", "--click", "000001.png,ten,10")
    assert r.returncode == 2 and "IMAGE,U,V" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = _cli("project", "place", str(path), "--model", "umichhandle", "--click", "nope.png,10,10")
    assert r.returncode == 2 and "nope.png" in r.stderr
    r = _cli("project", "place", str(path), "--object", "1", "--model", "umichhandle", "--click", "000001.png,1,1")
    assert r.returncode == 2 and "one of --object" in r.stderr


@pytest.mark.slow
def test_click_place_and_refine_end_at_the_truth(sequence):
    """The done-when of issue 27, once: a footprint click, place --model --click, refine."""
    _, inputs, truth, path = tag_map_project(sequence)
    model, T_true = truth[1]  # umichhandle: a T-handle, its yaw matters
    frame, uv = base_click(inputs, model, T_true, np.random.default_rng(PLACE_TEST_SEED))
    click = f"{inputs.sequence.frames[frame]},{uv[0]:.2f},{uv[1]:.2f}"
    r = _cli("project", "place", str(path), "--model", model, "--click", click, "--name", "clicked")
    assert r.returncode == 0, r.stderr
    m = re.search(r"added #(\d+) clicked", r.stdout)
    assert m and "orientation search" in r.stdout, r.stdout
    oid = int(m.group(1))
    placed = load_project(path, verify="skip").instance(oid).world_T_obj
    assert math.degrees(pose_error(inputs, model, T_true, placed)[1]) < 10.0  # inside Refine's basin
    r = _cli("project", "refine", str(path), "--object", str(oid))
    assert r.returncode == 0 and "kept (held-out" in r.stdout, r.stdout + r.stderr
    e = pose_error(inputs, model, T_true, load_project(path, verify="skip").instance(oid).world_T_obj)
    assert e[0] <= 3e-3 and math.degrees(e[1]) <= 1.0, e


@pytest.mark.slow
def test_gui_add_at_click_turns_it_by_the_search(sequence):
    from vispose.gui.actions import Actions
    from vispose.gui.session import open_session

    _, inputs, truth, path = tag_map_project(sequence)
    model, T_true = truth[3]  # whoihandle, the other T-handle
    frame, uv = base_click(inputs, model, T_true, np.random.default_rng(PLACE_TEST_SEED + 1))
    session = open_session(path)
    try:
        app = Actions(session)
        app.goto(frame)
        iid = app.add_at_pixel(model, uv)
        assert iid is not None and "orientation search" in app.state.status, app.state.status
        e = pose_error(inputs, model, T_true, session.project.instance(iid).world_T_obj)
        assert e[0] < 0.012 and math.degrees(e[1]) < 10.0, e
        app.undo()  # one undo step takes the whole placement back
        assert iid not in session.project.instances
    finally:
        session.close()


@pytest.mark.slow
def test_place_on_tag_searches_the_turns_about_the_tag(sequence):
    """A mount offset 40 degrees off in yaw (about the tag's normal): the search about the tag's
    normal turns it back; the right offset is the best of all and stays exactly."""
    from vispose.project.placing import load_tag_map
    from vispose.project.refine.placement import search_on_tag

    project, inputs, truth, _ = tag_map_project(sequence, with_objects=True)
    tags = load_tag_map(project.inputs.poses.path)
    model, T_true = truth[1]
    # a sticker of the handle's mount plate: the mapped tag nearest to it
    tag = min(tags.world_T_tag, key=lambda t: float(np.linalg.norm(tags.world_T_tag[t][:3, 3] - T_true[:3, 3])))
    wrong = turned_about_up(inputs, model, T_true, 40.0)
    placed = search_on_tag(project, inputs, 1, wrong, tag, tags)
    assert placed.kept and "orientation search" in placed.message, placed.message
    assert math.degrees(pose_error(inputs, model, T_true, placed.world_T_obj)[1]) < 6.0
    right = search_on_tag(project, inputs, 1, T_true, tag, tags)
    assert np.array_equal(right.world_T_obj, T_true) and "the start is the best" in right.message, right.message
    # the annotator's Place on tag runs the same search (one undo step)
    from vispose.gui.actions import Actions
    from vispose.gui.session import open_session
    from vispose.project import save_project
    from vispose.transforms import invert_T

    path = sequence / "on_tag.vispose.json"
    save_project(project, path)
    session = open_session(path)
    try:
        app = Actions(session)
        app.state.selected = 1
        app.place_on_tag(tag, invert_T(tags.world_T_tag[tag]) @ wrong)
        assert "orientation search" in app.state.status, app.state.status
        e = pose_error(inputs, model, T_true, session.project.instance(1).world_T_obj)
        assert math.degrees(e[1]) < 6.0, e
    finally:
        session.close()


@pytest.mark.slow
def test_place_object_on_tag_runs_the_search_a_new_instance_gets(sequence):
    """``project place --object ID --on-tag N`` with a mount offset 40 degrees off in yaw: the same
    orientation search as ``--model NAME --on-tag N`` turns it back (it used to keep the offset)."""
    from vispose.project.placing import load_tag_map
    from vispose.transforms import invert_T, matrix_to_quat

    project, inputs, truth, path = tag_map_project(sequence, with_objects=True)
    tags = load_tag_map(project.inputs.poses.path)
    model, T_true = truth[1]
    tag = min(tags.world_T_tag, key=lambda t: float(np.linalg.norm(tags.world_T_tag[t][:3, 3] - T_true[:3, 3])))
    tag_T_obj = invert_T(tags.world_T_tag[tag]) @ turned_about_up(inputs, model, T_true, 40.0)
    offset = ",".join(f"{v:.9f}" for v in (*tag_T_obj[:3, 3], *matrix_to_quat(tag_T_obj[:3, :3])))
    out = sequence / "on_tag_cli.vispose.json"
    for how, flags in (("--object", ["--object", "1"]), ("--model", ["--model", model])):
        res = _cli("project", "place", str(path), *flags, "--on-tag", str(tag), "--offset", offset, "-o", str(out))
        assert res.returncode == 0, res.stderr
        assert "orientation search" in res.stdout, res.stdout
        placed = load_project(out, verify="skip")
        oid = 1 if how == "--object" else max(placed.instances)
        e = pose_error(inputs, model, T_true, placed.instance(oid).world_T_obj)
        assert math.degrees(e[1]) < 6.0, (how, e, res.stdout)
    no = _cli("project", "place", str(path), "--object", "1", "--on-tag", str(tag), "--offset", offset, "--no-search")
    assert no.returncode == 0 and "orientation not searched" in no.stdout, no.stdout + no.stderr


@pytest.mark.slow
def test_refine_thirty_degrees_off_ends_right_or_is_reverted(sequence):
    project, inputs, truth, _ = tag_map_project(sequence, with_objects=True)
    for oid in (1, 3):  # the T-handles 30 degrees off in yaw (the soihandle is round)
        model, T = truth[oid]
        project.set_world_T_obj(oid, turned_about_up(inputs, model, T, 30.0 if oid == 1 else -30.0))
    refiner = ProjectRefiner(project, inputs, RefineOptions())
    try:
        for oid in (1, 3):
            model, T_true = truth[oid]
            start = np.array(project.instance(oid).world_T_obj)
            res = refiner.refine(oid)
            adds = adds_m(inputs, model, T_true, start, res.world_T_obj)
            deg = math.degrees(pose_error(inputs, model, T_true, res.world_T_obj)[1])
            if res.kept:
                assert deg <= 1.0 and adds[1] < adds[0], (oid, deg, adds, res.check)
            else:
                assert res.check.startswith("reverted: ") and "; try " in res.check
                assert np.array_equal(res.world_T_obj, start)
    finally:
        refiner.close()


@pytest.mark.slow
def test_the_acceptance_test_reverts_what_only_fits_its_own_frames(sequence, monkeypatch):
    from vispose.project.refine import accept

    project, inputs, truth, _ = tag_map_project(sequence, with_objects=True)
    refiner = ProjectRefiner(project, inputs, RefineOptions())
    try:
        model, T = truth[1]
        fit = refiner.frames_for(1)
        ok = check_change(refiner, 1, turned_about_up(inputs, model, T, 8.0), T, fit, tags=refiner.tag_map())
        assert ok.kept and ok.held_after_px < ok.held_before_px and ok.n_held >= 2, ok
        # gaining on its own frames, hardly on the held-out ones (the measured scores of a handle
        # refined from 30 deg to 37 deg off, ADD-S 11 -> 15 mm), against a right fit's
        start = turned_about_up(inputs, model, T, 8.0)
        for held, gain, kept in (((3.06, 3.02), 0.22, False), ((0.79, 0.62), 0.56, True), ((2.4, 0.5), 1.9, True)):
            monkeypatch.setattr(accept, "_pair_scores", lambda *_a, held=held: held)
            v = check_change(refiner, 1, start, T, fit, fit_gain_px=gain)
            assert v.kept == kept and (kept or "held-out frames confirm 0.04 px of the 0.22 px" in v.reason), v
        monkeypatch.undo()
        # 3 cm along the viewing ray of the one frame fitted: it hardly changes there, elsewhere it does
        ray = T[:3, 3] - inputs.world_T_cam[fit[0]][:3, 3]
        far = np.array(T)
        far[:3, 3] -= 0.03 * ray / np.linalg.norm(ray)  # toward the camera: up, off the plate
        bad = check_change(refiner, 1, T, far, fit[:1], tags=refiner.tag_map())
        assert not bad.kept and "held-out" in bad.reason and bad.text().startswith("reverted: "), bad
        # sunk 1 cm into the mount plate it stands on
        sunk = np.array(T)
        sunk[:3, 3] -= 0.01 * (T[:3, :3] @ np.asarray(inputs.model_info(model).up))
        low = check_change(refiner, 1, T, sunk, fit, tags=refiner.tag_map())
        assert not low.kept and "below the plane of tag" in low.reason, low
    finally:
        refiner.close()
