"""The Depth check of an object on a moving body, in a real window under Xvfb (run in a fresh
interpreter by ``test_depth_strip_mounted.py``, as ``gui_window_cases.py`` is): the strip shows
the carried object from the frames its body is posed in, each crop at its pose in that frame."""

from __future__ import annotations

import time

import numpy as np
import pytest
from gui_fixtures import make_sequence, xvfb_display
from skips import xvfb_or_skip

from vispose.transforms import make_T, rotvec_to_matrix

pytestmark = [pytest.mark.gui, pytest.mark.gl, pytest.mark.slow]

xvfb_or_skip(allow_module_level=True)

N, UNPOSED = 6, 4


def _world_T_body(i: int) -> np.ndarray:
    return make_T(rotvec_to_matrix([0.0, 0.2 * i, 0.0]), [0.01 * i, 0.0, 0.0])


def test_depth_check_of_a_mounted_object(tmp_path):
    from vispose.gui.app import AnnotatorApp
    from vispose.gui.session import open_session
    from vispose.project import new_project, save_project
    from vispose.tagslam.tum import save_tum

    seq = make_sequence(tmp_path, n_frames=N, size=(320, 256), with_project=False)
    bodies = tmp_path / "slam"
    bodies.mkdir()
    save_tum(bodies / "trajectory_arm.tum", {i * 10**9: _world_T_body(i) for i in range(N) if i != UNPOSED})
    project = new_project(seq.images, seq.camchain, seq.poses, name="scene", body_poses=bodies)
    carried = project.add_instance("umichhandle", body="arm", body_T_obj=np.eye(4), name="carried").id
    save_project(project, seq.project)
    with xvfb_display(1280, 900):
        session = open_session(seq.project, autosave_delay=0.3)
        app = AnnotatorApp(session, size=(1280, 900))
        app.open()
        try:
            app.state.selected = carried
            app.state.raise_panels.append("depth")

            def views() -> list[str]:
                return sorted(k for k in app.widgets if k.startswith("depth:") and k != "depth:measure")

            t_end = time.monotonic() + 30.0  # frames decode in the background
            while (len(views()) < 4 or any(la.texture is None for la in app._depth_layers.values())) and (
                time.monotonic() < t_end
            ):
                app.render_frame()
            shown = sorted(app._depth_layers)
            assert len(shown) >= 4 and UNPOSED not in shown, (shown, views())
            assert all(app._depth_layers[i].texture is not None for i in shown), shown
        finally:
            app.close()  # closes the session too
