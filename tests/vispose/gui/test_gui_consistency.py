"""The annotator's consistency figure goes stale the moment the object moves and is measured
again in the background once the pose stays put (#27 item 2): no window, the worker thread with
its own headless renderer."""

from __future__ import annotations

import numpy as np
from gui_fixtures import make_sequence

from vispose.gui.actions import Actions
from vispose.gui.consistency_worker import MEASURE_DELAY_S
from vispose.gui.session import open_session


def test_figure_stale_after_a_move_and_measured_again_in_the_background(tmp_path, headless_gl):
    seq = make_sequence(tmp_path, n_frames=4, size=(320, 256))
    session = open_session(seq.project)
    app = Actions(session)
    try:
        sel = app.state.selected
        assert sel is not None
        assert app.consistency_lines(sel)[2]  # not measured yet
        app.consistency_tick(10.0)
        app.consistency_tick(10.0 + MEASURE_DELAY_S)  # the selection, unmeasured: measured in the background
        assert app.consistency_worker().wait(60.0)
        assert app.consistency_tick(11.0)
        first = app.state.consistency[sel].figure
        fig, unc, stale = app.consistency_lines(sel)
        assert not stale and "offset" in fig and "good:" in fig and "uncertainty" in unc
        T = np.array(app.project.instance(sel).world_T_obj)
        T[:3, 3] += [0.01, 0.0, 0.0]
        app.set_pose(sel, T)
        assert app.consistency_lines(sel)[2]  # stale the moment it moved
        worker = app.consistency_worker()
        k = app.state.depth_frames
        app.consistency_tick(100.0)  # the pose changed: wait for it to stay put
        assert not worker.busy_with(sel, T, k)
        app.consistency_tick(100.0 + MEASURE_DELAY_S / 2)
        assert not worker.busy_with(sel, T, k)  # not yet: the edit may go on
        app.consistency_tick(100.0 + MEASURE_DELAY_S)  # put for the delay: measured in the background
        assert worker.wait(60.0)
        assert app.consistency_tick(101.0)  # the result is taken
        m = app.state.consistency[sel]
        assert not m.stale(T) and np.array_equal(m.world_T_obj, T) and m.figure is not first
        assert not app.consistency_lines(sel)[2]
        app.consistency_tick(102.0)
        assert not worker.busy_with(sel, T, app.state.depth_frames)  # fresh: nothing asked again
    finally:
        app.close_consistency_worker()
        session.close()
