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
        app.consistency_tick(10.0 + MEASURE_DELAY_S + 1e-6)  # the selection, unmeasured: measured in the background
        assert app.consistency_measuring()  # queued or running: the idle window waits longer
        assert app.consistency_worker().wait(60.0)
        assert not app.consistency_measuring()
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
        app.consistency_tick(
            100.0 + MEASURE_DELAY_S + 1e-6
        )  # put for the delay (+ the float sum's rounding): measured in the background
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


def test_reduced_frame_is_computed_once_per_image_and_goes_with_it():
    """The background measure reduces each cached frame to the figure's working scale once
    (the same pixels as a fresh resize), and the copy is dropped with its image."""
    import gc

    import cv2

    from vispose.project.refine import consistency

    rng = np.random.default_rng(3)
    image = rng.integers(0, 255, (97, 131, 3), dtype=np.uint8)
    first = consistency._reduced(image, (50, 37))
    assert np.array_equal(first, cv2.resize(image, (50, 37), interpolation=cv2.INTER_AREA))
    assert consistency._reduced(image, (50, 37)) is first  # reused
    again = consistency._reduced(image.copy(), (50, 37))  # another image: its own copy
    assert again is not first and np.array_equal(again, first)
    other = consistency._reduced(image, (40, 30))  # another size: resized again
    assert other.shape == (30, 40, 3)
    key = id(image)
    del image
    gc.collect()
    assert key not in consistency._REDUCED


def test_background_measure_reads_the_viewports_decoded_frames(tmp_path):
    """Session.read_frame (what the consistency worker reads): the prefetcher's copy when it
    holds the frame (no second decode), else decoded; the same pixels either way."""
    seq = make_sequence(tmp_path, n_frames=3, size=(160, 128))
    session = open_session(seq.project)
    try:
        cached = session.prefetcher.wait_for(1)
        assert cached is not None
        decoded = session.prefetcher.decoded
        assert session.read_frame(1) is cached and session.prefetcher.decoded == decoded
        assert session.prefetcher.peek(2) is None
        fresh = session.read_frame(2)  # not cached: decoded here, not queued
        assert np.array_equal(fresh, session.inputs.sequence.read(2)) and session.prefetcher.peek(2) is None
        assert np.array_equal(session.read_frame(1), session.inputs.sequence.read(1))
    finally:
        session.close()
