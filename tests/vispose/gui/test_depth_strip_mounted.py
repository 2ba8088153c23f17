"""The Depth check's frames (issue #26 §3): an object mounted on a moving body hides the selected
one at its pose in each frame, so a frame where the body carries it in front is left out, and a
frame where its body has no pose is not."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from gui_fixtures import make_sequence

from vispose.gui.session import open_session
from vispose.project import new_project, save_project
from vispose.tagslam.tum import save_tum
from vispose.transforms import make_T

N = 6
HIDDEN, UNPOSED = 2, 4  # the carried object is in front of the selected one in HIDDEN; no body pose in UNPOSED


@pytest.fixture
def app(tmp_path):
    seq = make_sequence(tmp_path, n_frames=N, size=(160, 128), with_project=False)

    # the body carries its object halfway along frame HIDDEN's (and UNPOSED's) line of sight to
    # the origin, and 3 m aside everywhere else
    def world_T_body(i: int) -> np.ndarray:
        eye = seq.world_T_cam[i][:3, 3]
        return make_T(np.eye(3), 0.5 * eye if i in (HIDDEN, UNPOSED) else [3.0, 0.0, 0.0])

    bodies = tmp_path / "slam"
    bodies.mkdir()
    save_tum(bodies / "trajectory_arm.tum", {i * 1_000_000_000: world_T_body(i) for i in range(N) if i != UNPOSED})
    project = new_project(seq.images, seq.camchain, seq.poses, name="scene", body_poses=bodies)
    project.add_instance("umichhandle", np.eye(4), name="selected")
    project.add_instance("umichhandle", body="arm", body_T_obj=np.eye(4), name="carried")
    save_project(project, seq.project)
    session = open_session(seq.project, autosave_delay=1.0)
    yield SimpleNamespace(session=session)
    session.close()


def test_a_mounted_object_hides_at_its_pose_in_each_frame(app):
    from vispose.gui.panels.depth_strip import strip_frames

    frames = strip_frames(app, 1, N)
    assert HIDDEN not in frames, frames  # carried in front of it there
    assert UNPOSED in frames, frames  # its body has no pose there: it hides nothing
    assert len(frames) == N - 1


def test_a_selected_mounted_object_is_shown_where_its_body_is_posed(app):
    """Selected, the carried object is chosen for in its body's frame: frame HIDDEN sees it
    large and near, UNPOSED has no pose of its body and is never shown."""
    from vispose.gui.panels.depth_strip import strip_frames

    frames = strip_frames(app, 2, N)
    assert HIDDEN in frames and UNPOSED not in frames, frames


@pytest.mark.gui
@pytest.mark.gl
@pytest.mark.slow
def test_depth_check_of_a_mounted_object_in_a_real_window(xvfb):
    """``gui_window_mounted_cases.py`` in a fresh interpreter (a process that made an EGL
    context current cannot then make a GLX window's current: see ``test_gui_window.py``)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from paths import ROOT

    env = dict(os.environ)
    env.pop("DISPLAY", None)
    cases = Path(__file__).resolve().parent / "gui_window_mounted_cases.py"
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(cases)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0 and " passed" in proc.stdout, proc.stdout[-6000:] + proc.stderr[-3000:]
