"""The annotator and an object mounted on a moving body (issue #26 §3): a move seen in one frame
edits ``body_T_obj`` once for all frames, undo restores it bit for bit, and a frame without a
pose of the body refuses the move in one line."""

from __future__ import annotations

import numpy as np
import pytest
from gui_fixtures import make_sequence

from vispose.errors import VisposeError
from vispose.gui.actions import Actions
from vispose.gui.session import open_session
from vispose.project import new_project, save_project
from vispose.tagslam.tum import save_tum
from vispose.transforms import invert_T, make_T, rotvec_to_matrix


def _world_T_body(i: int) -> np.ndarray:
    return make_T(rotvec_to_matrix([0.0, 0.1 * i, 0.0]), [0.02 * i, 0.0, 0.0])


@pytest.fixture
def actions(tmp_path):
    seq = make_sequence(tmp_path, n_frames=4, size=(96, 80), with_project=False)
    bodies = tmp_path / "slam"
    bodies.mkdir()
    save_tum(bodies / "trajectory_arm.tum", {i * 1_000_000_000: _world_T_body(i) for i in (0, 1, 3)})
    project = new_project(seq.images, seq.camchain, seq.poses, name="scene", body_poses=bodies)
    project.add_instance("umichhandle", body="arm", body_T_obj=make_T(np.eye(3), [0.0, 0.0, 0.05]), name="carried")
    save_project(project, seq.project)
    session = open_session(seq.project, autosave_delay=1.0)
    t = [0.0]
    session.clock = lambda: t[0]
    a = Actions(session)
    yield a
    session.close()


def test_moving_a_mounted_object_edits_body_T_obj_for_all_frames_with_undo(actions):
    p = actions.project
    iid = next(iter(p.instances))
    before = p.instance(iid).body_T_obj.copy()
    actions.state.selected = iid
    actions.goto(1)
    seen = actions.selected_pose()
    assert np.allclose(seen, _world_T_body(1) @ before)
    actions.nudge_translate(0, 1)
    after = p.instance(iid).body_T_obj
    assert not np.allclose(after, before)
    moved = p.world_T_obj(iid, "000001.png")
    # the move as seen in frame 1 holds in frame 3 through the body: one body_T_obj for all frames
    assert np.allclose(p.world_T_obj(iid, "000003.png"), _world_T_body(3) @ invert_T(_world_T_body(1)) @ moved)
    assert np.allclose(after, invert_T(_world_T_body(1)) @ moved)
    actions.undo()
    assert np.array_equal(p.instance(iid).body_T_obj, before)
    actions.goto(2)  # no pose of the body in this frame
    assert actions.selected_pose() is None
    with pytest.raises(VisposeError, match="no pose of the body"):
        actions.nudge_translate(0, 1)
    assert np.array_equal(p.instance(iid).body_T_obj, before)


def test_a_mounted_objects_fit_uncertainty_is_kept_with_its_move_and_undone(actions):
    """Refine (or a click solve) of a mounted object gives the uncertainty of its body_T_obj (in
    the body's frame); the move that applies it keeps it with the object (it was dropped), and
    undo restores the one before."""
    from vispose.gui.commands import SetPose
    from vispose.project.uncertainty import PoseUncertainty

    p = actions.project
    iid = next(iter(p.instances))
    before = p.world_T_obj(iid, "000001.png")
    after = before @ make_T(np.eye(3), [0.003, 0.0, 0.0])
    unc = PoseUncertainty(
        np.diag([1e-4, 1e-4, 1e-4, 1e-6, 1e-6, 4e-6]), np.zeros(3), np.array([0.0, 0.0, 1.0]), "000001.png", 1.0,
        "edges", True,
    )  # fmt: skip
    actions.session.apply(
        SetPose(iid, np.array(before), after, label="refine", frame="000001.png", after_uncertainty=unc)
    )
    assert p.instance(iid).uncertainty is unc
    assert np.allclose(p.world_T_obj(iid, "000001.png"), after)
    actions.undo()
    assert p.instance(iid).uncertainty is None
    assert np.allclose(p.world_T_obj(iid, "000001.png"), before)
