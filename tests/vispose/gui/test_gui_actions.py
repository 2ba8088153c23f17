"""The annotator's actions without a window: every action is a method, edits are undoable, the
quit and recovery prompts, the CLI's errors."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from gui_fixtures import make_sequence

from vispose.errors import VisposeError
from vispose.gui import autosave
from vispose.gui.actions import Actions
from vispose.gui.session import open_session, start_session
from vispose.project import load_project


@pytest.fixture
def seq(tmp_path):
    return make_sequence(tmp_path, n_frames=4, size=(96, 80))


@pytest.fixture
def actions(seq):
    t = [0.0]
    session = open_session(seq.project, autosave_delay=1.0)
    session.clock = lambda: t[0]
    a = Actions(session)
    a._time = t  # type: ignore[attr-defined]
    yield a
    session.close()


def test_objects_add_duplicate_rename_category_delete_and_undo(actions):
    n0 = len(actions.project.instances)
    iid = actions.add_object("soihandle")
    assert actions.state.selected == iid and len(actions.project.instances) == n0 + 1
    T = actions.project.instance(iid).world_T_obj
    c_cam = (np.linalg.inv(actions.world_T_cam()) @ T)[:3, 3]
    assert c_cam[2] > 0.25 and np.allclose(c_cam[:2], 0)  # in front of the camera
    dup = actions.duplicate_selected()
    assert dup is not None and actions.project.instance(dup).name.endswith("copy")
    actions.rename(dup, "spare")
    actions.set_category(dup, "whoihandle")
    assert actions.project.instance(dup).model == "whoihandle"
    with pytest.raises(VisposeError):
        actions.set_category(dup, "no-such-model")
    actions.delete_selected()
    assert dup not in actions.project.instances
    for _ in range(5):
        actions.undo()
    assert len(actions.project.instances) == n0
    actions.select_next()
    actions.deselect()
    assert actions.state.selected is None
    actions.nudge_translate(0, 1)
    assert "select an object" in actions.state.status


def test_nudges_fields_and_edit_frames(actions):
    iid = actions.state.selected
    T0 = np.array(actions.project.instance(iid).world_T_obj)
    actions.set_edit_frame("world")
    actions.nudge_translate(2, -1, fine=True)
    T1 = actions.project.instance(iid).world_T_obj
    assert np.allclose(T1[:3, 3] - T0[:3, 3], [0, 0, -actions.state.edit.fine_translation])
    actions.nudge_rotate(1, 1)
    f = actions.fields()
    f[0] = 0.123
    f[5] += 5.0
    actions.set_fields(f)
    T2 = actions.project.instance(iid).world_T_obj
    assert math.isclose(T2[0, 3], 0.123)
    actions.state.edit.field_frame = "camera"
    fc = actions.fields()
    cam = np.linalg.inv(actions.world_T_cam()) @ T2
    assert np.allclose(fc[:3], cam[:3, 3])
    actions.cycle_edit_frame()
    assert actions.state.edit.frame == "camera"
    with pytest.raises(VisposeError):
        actions.set_edit_frame("diagonal")


def test_poseless_frame_refuses_camera_edits(actions, seq):
    actions.session.inputs.world_T_cam[2] = None
    actions.goto(2)
    T0 = np.array(actions.selected_pose())
    actions.nudge_translate(0, 1)
    assert "no camera pose" in actions.state.status
    assert np.allclose(actions.selected_pose(), T0)
    assert "(no pose)" in actions.status_line()


def test_autosave_quit_prompt_and_recovery_flow(actions, seq):
    t = actions._time
    iid = actions.state.selected
    actions.nudge_translate(1, 1)
    moved = np.array(actions.selected_pose())
    t[0] = 0.5
    assert not actions.session.tick()
    t[0] = 1.2
    assert actions.session.tick()
    actions.request_quit()
    assert actions.state.prompt.kind == "quit" and not actions.state.should_close
    actions.answer_quit("cancel")
    assert actions.state.prompt is None and not actions.state.should_close
    actions.nudge_translate(1, -1)
    actions.nudge_translate(1, 1)  # pending autosave ...
    actions.request_quit()
    actions.answer_quit("discard")  # ... dropped with the recovery file; a last tick writes nothing
    assert actions.state.should_close and not actions.session.tick(force=True)
    assert autosave.find_recovery(seq.project) is None
    actions.session.tick(force=True)
    actions.state.should_close = False
    actions.nudge_translate(1, -1)
    actions.nudge_translate(1, 1)
    t[0] = 10.0
    assert actions.session.tick()
    # a "crash": the next session finds the recovery file and offers it
    actions.session.close()
    again = Actions(open_session(seq.project))
    try:
        assert again.state.prompt is not None and again.state.prompt.kind == "recover"
        again.answer_recovery("recover")
        assert np.allclose(again.project.instance(iid).world_T_obj, moved)
        assert again.session.dirty
        again.request_quit()
        again.answer_quit("save")
        assert again.state.should_close
        assert np.allclose(load_project(seq.project).instance(iid).world_T_obj, moved)
        assert autosave.find_recovery(seq.project) is None
    finally:
        again.session.close()


def test_discard_recovery_keeps_the_saved_project(actions, seq):
    iid = actions.state.selected
    saved = np.array(actions.selected_pose())
    actions.nudge_rotate(0, 1)
    actions.session.tick(force=True)
    actions.session.close()
    again = Actions(open_session(seq.project))
    try:
        again.answer_recovery("discard")
        assert np.allclose(again.project.instance(iid).world_T_obj, saved)
        assert autosave.find_recovery(seq.project) is None
        with pytest.raises(VisposeError):
            again.answer_recovery("maybe")
    finally:
        again.session.close()


def test_timeline_review_display_actions(actions):
    a = actions
    a.goto(99)
    assert a.state.frame == a.session.n_frames - 1
    a.step(-10)
    assert a.state.frame == 0
    a.toggle_frame_excluded()
    a.toggle_object_excluded()
    name = a.frame_name()
    assert a.project.is_frame_excluded(name) and a.project.is_object_excluded(name, a.state.selected)
    a.goto(2)
    a.jump_flagged(1)
    assert a.state.frame == 0
    a.jump_outlier(1)
    assert "no suggested outliers" in a.state.status
    a.play(0.0)
    assert not a.advance_playback(0.05) and a.advance_playback(0.11)
    assert a.state.frame == 1
    a.pause()
    a.toggle_pin()
    assert a.state.contact.pinned == [1]
    a.cycle_render_mode()
    assert a.state.display_of(a.state.selected).mode == "solid"
    a.set_alpha(a.state.selected, 3.0)
    assert a.state.display_of(a.state.selected).alpha == 1.0
    a.toggle_visible()
    a.toggle_boxes()
    a.toggle_models()
    a.cycle_enhancement()
    assert a.state.view.enhancement.mode == "stretch"
    with pytest.raises(VisposeError):
        a.set_render_mode(a.state.selected, "sketchy")
    a.undo()
    a.undo()
    assert not a.project.is_frame_excluded(name)


def test_start_session_saves_a_new_project(seq, tmp_path):
    target = tmp_path / "new.vispose.json"
    s = start_session(seq.images, seq.camchain, seq.poses, project_path=target)
    try:
        assert target.is_file() and s.n_frames == 4 and not s.dirty
    finally:
        s.close()
    with pytest.raises(VisposeError, match="already exists"):
        start_session(seq.images, seq.camchain, seq.poses, project_path=target)


def test_start_session_with_a_camera_that_does_not_load_writes_nothing(seq, tmp_path):
    bad = tmp_path / "broken_camchain.yaml"
    bad.write_text("cam0: {camera_model: pinhole}\n")
    target = tmp_path / "new.vispose.json"
    with pytest.raises(VisposeError, match="broken_camchain"):
        start_session(seq.images, bad, seq.poses, project_path=target)
    assert not target.exists()


def test_cli_help_and_bad_arguments(seq):
    run = [sys.executable, "-m", "vispose", "annotate"]
    out = subprocess.run([*run, "--help"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and "example:" in out.stdout
    for args, words in (
        ([], "nothing to open"),
        (["--images", str(seq.images)], "needs --camera, --poses"),
        ([str(seq.project), "--images", str(seq.images)], "not both"),
        ([str(seq.project), "--autosave-delay", "0"], "autosave-delay"),
    ):
        bad = subprocess.run([*run, *args], capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2, (args, bad.stderr)
        assert words in bad.stderr and len(bad.stderr.strip().splitlines()) == 1


def test_quality_outliers_and_flagged_frames(seq, tmp_path):
    q = tmp_path / "quality.csv"
    q.write_text(
        "image,n_tags,rms_px,max_px,single_tag,ambiguous,interpolated,position_sigma_m,rotation_sigma_deg,flag\n"
        "000000.png,3,0.4,0.6,0,0,0,0.001,0.1,\n"
        "000001.png,1,0.3,0.5,1,0,0,0.004,0.5,single_tag\n"
        "000002.png,3,2.8,4.0,0,0,0,0.001,0.1,\n"
        "000003.png,3,0.5,0.7,0,0,0,0.001,0.1,ok\n"
    )
    s = start_session(seq.images, seq.camchain, seq.poses, quality=q, project_path=tmp_path / "q.vispose.json")
    a = Actions(s)
    try:
        assert s.outlier_flags() == [False, True, True, False]
        assert a.project.is_frame_excluded("000001.png")  # flagged by tag SLAM: excluded at start
        assert not a.project.is_frame_excluded("000002.png")  # high RMS: only suggested
        a.goto(0)
        a.jump_outlier(1)
        assert a.state.frame == 1
        a.jump_outlier(1)
        assert a.state.frame == 2
        a.jump_outlier(-1)
        assert a.state.frame == 1
        assert s.rms_px(2) == pytest.approx(2.8) and s.quality_flag(1) == "single_tag"
    finally:
        s.close()


def test_add_object_from_a_mesh_file(actions, tmp_path):
    import trimesh

    mesh_path = tmp_path / "box.ply"
    trimesh.creation.box(extents=(0.05, 0.03, 0.02)).export(mesh_path)
    iid = actions.add_object(str(mesh_path))
    inst = actions.project.instance(iid)
    assert inst.model == str(mesh_path)
    assert len(actions.session.mesh(inst.model).vertices) == 8
    with pytest.raises(VisposeError):
        actions.add_object(str(tmp_path / "missing.ply"))


def test_locks_are_saved_restored_after_a_crash_and_undoable(actions, seq):
    """A lock is part of the project: undoable, and it survives a crash (the autosave's recovery
    file) and a save and reopen."""
    t = actions._time
    iid = actions.state.selected
    T0 = np.array(actions.selected_pose())
    actions.toggle_lock()
    assert actions.project.instance(iid).locked and actions.session.dirty
    actions.undo()
    assert not actions.project.instance(iid).locked
    actions.redo()
    assert actions.project.instance(iid).locked
    actions.nudge_translate(1, 1)
    assert np.array_equal(actions.selected_pose(), T0) and "locked" in actions.state.status
    t[0] = 10.0
    assert actions.session.tick()  # autosaved, then the "crash"
    actions.session.close()
    again = Actions(open_session(seq.project))
    try:
        assert again.state.prompt is not None and again.state.prompt.kind == "recover"
        again.answer_recovery("recover")
        assert again.project.instance(iid).locked
        again.request_quit()
        again.answer_quit("save")
    finally:
        again.session.close()
    assert load_project(seq.project).instance(iid).locked
    reopened = Actions(open_session(seq.project))
    try:
        assert reopened.project.instance(iid).locked
        reopened.state.selected = iid
        reopened.toggle_lock()
        assert not reopened.project.instance(iid).locked
    finally:
        reopened.session.close()
