"""Annotator logic without GL: undo/redo, autosave and recovery, timeline, picking, viewport, keys."""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from gui_fixtures import make_sequence

from vispose.errors import VisposeError
from vispose.gui import autosave, commands, picking, shortcuts, timeline, viewport
from vispose.gui.state import Enhancement, GuiState
from vispose.project import AnnotationProject, load_project, save_project
from vispose.project.schema import project_to_dict
from vispose.transforms import make_T, rotvec_to_matrix


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    return make_sequence(tmp_path_factory.mktemp("guiseq"), n_frames=4, size=(96, 80))


@pytest.fixture
def project(seq) -> AnnotationProject:
    return load_project(seq.project)


def _T(x: float, angle: float = 0.0) -> np.ndarray:
    return make_T(rotvec_to_matrix([0.0, angle, 0.0]), [x, 0.0, 0.5])


# ------------------------------------------------------------------------------- commands


def test_undo_redo_every_edit_kind(project):
    stack = commands.CommandStack(project)
    iid = project.sorted_instances()[0].id
    before = project_to_dict(project)
    T0 = np.array(project.instance(iid).world_T_obj)
    stack.push(commands.SetPose(iid, T0, _T(0.1)))
    add = stack.push(commands.AddInstance("soihandle", _T(0.2), name="second"))
    new_id = add.instance_id
    stack.push(commands.Rename(new_id, "second", "renamed"))
    stack.push(commands.SetCategory(new_id, "soihandle", "whoihandle"))
    stack.push(commands.SetObjectExcluded("000001.png", new_id, True))
    stack.push(commands.SetFrameExcluded("000002.png", True))
    stack.push(commands.DeleteInstance(new_id))
    assert new_id not in project.instances
    assert np.allclose(project.instance(iid).world_T_obj, _T(0.1))
    assert project.is_frame_excluded("000002.png")
    after = project_to_dict(project)
    for _ in range(7):
        assert stack.undo() is not None
    assert stack.undo() is None
    now = project_to_dict(project)
    for key in ("objects", "excluded_frames", "excluded_objects"):
        if key in before:
            assert now[key] == before[key], key
    assert np.allclose(project.instance(iid).world_T_obj, T0)
    for _ in range(7):
        stack.redo()
    assert project_to_dict(project).get("objects") == after.get("objects")
    assert project_to_dict(project).get("excluded_frames") == after.get("excluded_frames")


def test_delete_undo_restores_per_frame_exclusions(project):
    stack = commands.CommandStack(project)
    iid = project.sorted_instances()[0].id
    stack.push(commands.SetObjectExcluded("000003.png", iid, True))
    stack.push(commands.DeleteInstance(iid))
    assert not project.is_object_excluded("000003.png", iid)
    stack.undo()
    assert project.is_object_excluded("000003.png", iid)


def test_gesture_merges_into_one_undo_step_and_dirty_tracks_saves(project):
    stack = commands.CommandStack(project)
    iid = project.sorted_instances()[0].id
    T0 = np.array(project.instance(iid).world_T_obj)
    assert not stack.dirty
    token = object()
    for k in range(5):
        stack.push(commands.SetPose(iid, T0, _T(0.01 * (k + 1)), gesture=token))
    assert len(stack) == 1 and stack.dirty
    stack.mark_saved()
    assert not stack.dirty
    stack.push(commands.SetPose(iid, _T(0.05), _T(0.3), gesture=token))  # never merges into the saved step
    assert len(stack) == 2 and stack.dirty
    stack.undo()
    assert not stack.dirty  # back at the saved state
    stack.undo()
    assert stack.dirty
    assert np.allclose(project.instance(iid).world_T_obj, T0)


def test_listeners_called_and_redo_cleared(project):
    stack = commands.CommandStack(project)
    calls = []
    stack.listeners.append(lambda s: calls.append(s.state))
    iid = project.sorted_instances()[0].id
    T0 = np.array(project.instance(iid).world_T_obj)
    stack.push(commands.SetPose(iid, T0, _T(0.1)))
    stack.undo()
    assert stack.can_redo
    stack.push(commands.SetPose(iid, T0, _T(0.2)))
    assert not stack.can_redo
    assert len(calls) == 3


# ------------------------------------------------------------------------------- autosave


def test_autosave_writes_within_delay_and_recovers(seq, project, tmp_path):
    path = tmp_path / "p.vispose.json"
    save_project(project, path)
    saver = autosave.Autosaver(path, delay=2.0)
    iid = project.sorted_instances()[0].id
    project.set_world_T_obj(iid, _T(0.123))
    saver.edited(100.0)
    assert not saver.tick(101.0, project)
    saver.edited(101.5)  # later edits do not postpone the write
    assert saver.tick(102.0, project)
    rec = autosave.find_recovery(path)
    assert rec is not None and rec.newer_than_project
    assert "autosaved" in rec.describe()
    # this project's inputs lie in another folder: recovery, like opening, needs --allow-outside
    with pytest.raises(VisposeError, match="outside"):
        autosave.load_recovery(path)
    restored = autosave.load_recovery(path, allow_outside=True)
    assert np.allclose(restored.instance(iid).world_T_obj, _T(0.123))
    # the real project file is untouched by autosave
    saved = load_project(path, allow_outside=True)
    assert np.allclose(saved.instance(iid).world_T_obj, project.instance(iid).world_T_obj) is False
    saver.saved()
    assert autosave.find_recovery(path) is None


def test_autosave_is_atomic_and_keeps_trying_on_error(project, tmp_path, monkeypatch):
    path = tmp_path / "q.vispose.json"
    saver = autosave.Autosaver(path, delay=0.0)
    saver.edited(0.0)

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(autosave, "save_json", boom)
    assert not saver.tick(1.0, project)
    assert saver.last_error and "No space" in saver.last_error and saver.pending
    assert not autosave.recovery_path(path).exists()
    monkeypatch.undo()
    assert saver.tick(5.0, project)
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


# ------------------------------------------------------------------------------- timeline


def test_playback_clock_drops_instead_of_bursting():
    clock = timeline.PlaybackClock(fps=10.0)
    clock.start(0.0)
    assert not clock.due(0.05)
    assert clock.due(0.1)
    assert not clock.due(0.15)
    assert clock.due(1.0)  # a long stall: one step, then re-anchored
    assert not clock.due(1.05)
    assert clock.due(1.1)


def _simulated_playback(frame_time: float, paced: bool, seconds: float = 3.0) -> list[float]:
    """Times at which playback steps reach the screen, for a loop whose frames take
    ``frame_time`` seconds to draw (the interactive loop's pass, simulated)."""
    clock = timeline.PlaybackClock(fps=10.0)
    t, shown = 0.0, []
    clock.start(t)
    while t < seconds:
        if paced:
            t += timeline.pacing_wait(clock.time_to_next(t), frame_time)
        stepped = clock.due(t)
        t += frame_time  # drawing the frame
        if stepped:
            shown.append(t)
    return shown


def test_pacing_shows_each_step_at_a_steady_interval():
    for frame_time in (0.013, 0.045, 0.07):
        paced = np.diff(_simulated_playback(frame_time, paced=True))
        assert len(paced) >= 28 and np.allclose(paced, 0.1, atol=1e-9), frame_time
        unpaced = np.diff(_simulated_playback(frame_time, paced=False))
        assert abs(unpaced.mean() - 0.1) < 0.01 and unpaced.max() - unpaced.min() > 0.005  # jitter
    assert timeline.pacing_wait(0.03, 0.05) == 0.03  # due within a frame: wait for it
    assert timeline.pacing_wait(0.2, 0.05) == 0.0  # far off: draw now, stay responsive
    assert timeline.pacing_wait(0.0, 0.05) == 0.0


def test_step_flagged_spread_and_contact_sheet():
    assert timeline.step_frame(3, 1, 5) == 4
    assert timeline.step_frame(4, 1, 5) == 4
    assert timeline.step_frame(4, 1, 5, loop=True) == 0
    assert timeline.step_frame(0, -10, 5) == 0
    flags = [False, True, False, False, True]
    assert timeline.next_flagged(flags, 1, 1) == 4
    assert timeline.next_flagged(flags, 4, 1) == 1
    assert timeline.next_flagged(flags, 1, -1) == 4
    assert timeline.next_flagged([False] * 3, 0) is None
    assert timeline.spread_frames(range(100), 5) == [0, 25, 50, 74, 99]
    assert timeline.spread_frames([3, 7], 5) == [3, 7]
    sheet = timeline.contact_sheet_frames(list(range(0, 50)), 4, pinned=[10])
    assert 10 in sheet and len(sheet) == 4 and sheet == sorted(sheet)
    assert timeline.contact_sheet_frames(list(range(50)), 4, pinned=[1, 2], auto=False) == [1, 2]
    assert timeline.suggested_outliers([0.5, 3.0, None, float("nan")], [False, False, True, False]) == [
        False,
        True,
        True,
        False,
    ]


def test_prefetcher_decodes_ahead_in_a_thread_and_reduces():
    main = threading.get_ident()
    threads = set()

    def decode(i):
        threads.add(threading.get_ident())
        if i == 7:
            raise ValueError("corrupt frame")
        time.sleep(0.01)
        return np.full((40, 60, 3), i, np.uint8)

    pf = timeline.FramePrefetcher(decode, capacity=8)
    try:
        assert pf.request(0) is None
        img = pf.wait_for(0)
        assert img is not None and img.shape == (40, 60, 3)
        pf.prefetch([1, 2, 3], scale=0.5)
        deadline = time.time() + 5
        while pf.get(3, 0.5) is None and time.time() < deadline:
            time.sleep(0.01)
        small = pf.get(3, 0.5)
        assert small is not None and small.shape == (20, 30, 3) and small[0, 0, 0] == 3
        assert pf.get(0, 0.5) is img  # a full frame serves reduced requests
        assert pf.best(3) is small and pf.best(99) is None
        half = pf.scaled(0, 0.5)  # reduced once from the full frame, then served from the cache
        assert half is not None and half.shape == (20, 30, 3) and half[0, 0, 0] == 0
        assert pf.scaled(0, 0.5) is half and pf.get(0, 0.5) is half and pf.scaled(99, 0.5) is None
        assert pf.request(11, 1.0, low=True) is None and pf.request(12, 1.0) is None
        assert pf.wait_for(11) is not None and pf.wait_for(12) is not None
        # a reduced wait is served by the full frame, unless the exact copy is asked for
        assert pf.wait_for(11, 0.5).shape == (40, 60, 3)
        exact = pf.wait_for(11, 0.5, exact=True)
        assert exact is not None and exact.shape == (20, 30, 3) and pf.get(11, 0.5) is exact
        assert pf.wait_for(7, timeout=2) is None and "corrupt" in (pf.error(7) or "")
        assert main not in threads
        for i in range(20):
            pf.wait_for(i + 20)
        assert pf.get(0) is None  # LRU evicted
    finally:
        pf.close()


# ------------------------------------------------------------------------------- picking / viewport


def test_prefetcher_wakes_the_window_for_requests_only_and_defers_to_it():
    import sys

    woken: list[int] = []
    release = threading.Event()

    def decode(i):
        if i == 5:
            release.wait(5.0)
        return np.full((64, 96, 3), i, np.uint8)

    pf = timeline.FramePrefetcher(decode, capacity=16)
    pf.on_ready = lambda: woken.append(1)
    try:
        if sys.platform.startswith("linux"):  # the decoding thread runs at a lower priority
            worker = pf._thread.native_id
            assert worker is not None
            nice = os.getpriority(os.PRIO_PROCESS, worker)
            assert nice >= os.getpriority(os.PRIO_PROCESS, threading.get_native_id()) + timeline.DECODE_NICENESS
        pf.prefetch([1, 2], scale=1.0)  # ahead of the playhead: nobody waits, nothing wakes
        deadline = time.time() + 5
        while (pf.get(1) is None or pf.get(2) is None) and time.time() < deadline:
            time.sleep(0.01)
        assert pf.get(2) is not None and woken == []
        assert pf.wait_for(3) is not None and woken == [1]  # a request: the idle loop is woken
        # a view needing the reduced copy the worker is making waits for it (no second reduction)
        release.clear()
        pf.request(5, 1.0)
        time.sleep(0.05)
        pf.request(5, 0.5)
        threading.Timer(0.1, release.set).start()
        assert pf.wait_for(5) is not None
        half = pf.scaled(5, 0.5)
        assert half is not None and half.shape == (32, 48, 3)
        assert pf.get(5, 0.5) is half
    finally:
        release.set()
        pf.close()


def test_shrink_is_close_to_area_averaging():
    import cv2

    rng = np.random.default_rng(4)
    # detail of about 20 px, and for the thumbnail sizes of about 80 px (a display copy cannot
    # show detail finer than its pixels either way; two box filters differ there)
    fine = cv2.resize((rng.random((128, 153, 3)) * 255).astype(np.uint8), (2448, 2048), interpolation=cv2.INTER_CUBIC)
    coarse = cv2.resize((rng.random((26, 31, 3)) * 255).astype(np.uint8), (2448, 2048), interpolation=cv2.INTER_CUBIC)
    for size in ((944, 790), (612, 512), (1224, 1024), (160, 134), (97, 81), (2448, 2048)):
        img = fine if size[0] > 500 else coarse
        out = viewport.shrink(img, size)
        assert out.shape == (size[1], size[0], 3) and out.dtype == np.uint8
        ref = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
        assert np.abs(out.astype(int) - ref.astype(int)).mean() < (1.0 if size[0] > 500 else 2.0), size
    assert viewport.shrink(fine[:100, :100], (150, 150)).shape == (150, 150, 3)  # enlarging


def test_pick_direct_near_and_scaled_buffers():
    ids = np.zeros((20, 30), np.int32)
    ids[5:8, 10:12] = 3
    ids[15, 25] = 2
    assert picking.pick_id(ids, (10, 5)) == 3
    assert picking.pick_id(ids, (14, 6), radius=4) == 3
    assert picking.pick_id(ids, (14, 6), radius=1) == 0
    assert picking.pick_id(ids, (-1, 6)) == 0
    # a half-resolution id buffer of a 60x40 image
    assert picking.pick_at(ids, (21.0, 11.0), (60, 40), radius=0) == 3
    assert picking.ids_near(ids, (12, 8), radius=20)[0] == 3
    assert set(picking.ids_near(ids, (20, 12), radius=20)) == {2, 3}
    assert picking.cycle_pick([3, 2], 3) == 2 and picking.cycle_pick([3, 2], None) == 3


def test_view_transform_round_trip_zoom_about_and_pan():
    vt = viewport.ViewTransform((2448, 2048), (1000.0, 800.0), 0.5, (1223.5, 1023.5))
    uv = np.array([[100.0, 200.0], [2000.0, 1500.0]])
    assert np.allclose(vt.screen_to_image(vt.image_to_screen(uv)), uv)
    z, c = viewport.zoom_about(vt, (300.0, 250.0), 4.0)
    vt2 = viewport.ViewTransform(vt.image_size, vt.view_size, z, c)
    assert np.allclose(vt2.screen_to_image([(300.0, 250.0)]), vt.screen_to_image([(300.0, 250.0)]))
    zoom, centre = viewport.fit_zoom((2448, 2048), (1000.0, 800.0))
    fit = viewport.ViewTransform((2448, 2048), (1000.0, 800.0), zoom, centre)
    x0, y0, x1, y1 = fit.image_rect_on_screen()
    assert x0 >= -1e-6 and y0 >= -1e-6 and x1 <= 1000 + 1e-6 and y1 <= 800 + 1e-6
    assert max(x1 - x0 - 1000, y1 - y0 - 800) > -1e-6
    c2 = viewport.pan_by(vt, (50.0, -20.0))
    assert np.allclose(c2, (1223.5 - 100.0, 1023.5 + 40.0))
    t = vt.texture_uv((-0.5, -0.5, 2447.5, 2047.5))
    assert np.allclose(t, (0, 0, 1, 1))


def test_enhancement_is_display_only():
    rng = np.random.default_rng(1)
    img = (rng.random((64, 80, 3)) * 60 + 50).astype(np.uint8)
    keep = img.copy()
    for mode in ("stretch", "clahe"):
        out = viewport.enhance(img, Enhancement(mode=mode, gamma=1.5))
        assert out.shape == img.shape and out.dtype == np.uint8
        assert out.std() > img.std()
    assert viewport.enhance(img, Enhancement()) is img
    assert np.array_equal(img, keep)


def test_shortcuts_unique_and_matching():
    assert shortcuts.check_unique() == []
    sc, fine = shortcuts.match("d", frozenset())
    assert sc.action == "nudge_translate" and not fine
    sc, fine = shortcuts.match("d", frozenset({"shift"}))
    assert sc.action == "nudge_translate" and fine
    assert shortcuts.match("z", frozenset({"ctrl"}))[0].action == "undo"
    assert shortcuts.match("z", frozenset({"ctrl", "shift"}))[0].action == "redo"
    assert shortcuts.match("z", frozenset()) is None


def test_gui_state_display_defaults_and_frame_cycle():
    st = GuiState()
    assert st.display_of(3).mode == "outline"
    k = st.display_key()
    st.display_of(3).alpha = 0.3
    assert st.display_key() != k
    assert [st.edit.cycle_frame() for _ in range(3)] == ["object", "world", "camera"]
    st.edit.fine = True
    assert st.edit.translation_step == st.edit.fine_translation


def test_recovery_path_beside_project(tmp_path):
    p = tmp_path / "a.vispose.json"
    assert autosave.recovery_path(p) == tmp_path / "a.vispose.json.autosave"
    assert autosave.find_recovery(p) is None
    autosave.discard_recovery(p)  # absent: no error
    assert not os.path.exists(autosave.recovery_path(p))


# ------------------------------------------------------------------------------- tag overlay


def test_tag_overlay_reprojects_the_mapped_corners(seq, tmp_path):
    import yaml

    from vispose.gui.tag_overlay import load_tag_overlay, parse_tag_corners
    from vispose.tagslam.outputs import tag_map_document
    from vispose.tagslam.tag_model import tag_corners_tag

    cam, T_cam = seq.camera, seq.world_T_cam[1]
    world_T_tag = make_T(rotvec_to_matrix([0.0, 0.2, 0.0]), [0.02, 0.01, 0.05])
    corners_world = tag_corners_tag(0.05) @ world_T_tag[:3, :3].T + world_T_tag[:3, 3]
    cam_T_world = np.linalg.inv(T_cam)
    uv = cam.project(corners_world @ cam_T_world[:3, :3].T + cam_T_world[:3, 3])
    lines = ["# time_stamp tagid cameraid corner u v"]
    for k in range(4):
        lines.append(f"1 7 0 {k} {uv[k, 0] + (2.0 if k == 0 else 0.0):.4f} {uv[k, 1]:.4f}")
    (tmp_path / "tag_corners.txt").write_text("\n".join(lines) + "\n")
    doc = tag_map_document({7: world_T_tag}, {7: 0.05}, {})
    (tmp_path / "poses.yaml").write_text(yaml.safe_dump(doc))
    overlay = load_tag_overlay(tmp_path / "camera_poses.csv")
    assert overlay is not None
    (obs,) = overlay.observations(1, T_cam, cam)
    assert obs.tag_id == 7 and np.all(obs.valid)
    assert np.allclose(obs.projected_uv[1:], obs.detected_uv[1:], atol=1e-3)
    assert np.isclose(obs.rms_px(), 1.0, atol=1e-3)  # one corner 2 px off: sqrt(4 / 4)
    assert overlay.observations(0, T_cam, cam) == []
    assert overlay.observations(1, None, cam)[0].projected_uv is None
    assert load_tag_overlay(tmp_path / "elsewhere" / "camera_poses.csv") is None
    (tmp_path / "bad.txt").write_text("1 7 0 9 1.0 2.0\n")
    from vispose.errors import VisposeError

    with pytest.raises(VisposeError, match=r"bad\.txt:1"):
        parse_tag_corners(tmp_path / "bad.txt")


def test_annotate_without_a_display_is_one_line(tmp_path):
    """No display: exit status 2 and one line naming GLFW's reason and the fix, not GLFW's
    own warnings or a traceback."""
    import subprocess
    import sys

    project = make_sequence(tmp_path, n_frames=2, size=(96, 80)).project
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    proc = subprocess.run(
        [sys.executable, "-m", "vispose", "annotate", str(project)],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "could not initialise GLFW" in lines[0] and "Xvfb" in lines[0], proc.stderr
    assert "DISPLAY" in lines[0]  # GLFW's own reason


@pytest.mark.parametrize("avail", [96 + 8, 150, 500, 879, 880, 1500, 3000])
@pytest.mark.parametrize("n", [1, 3, 6, 16])
def test_thumbnail_row_fits_its_panel(avail, n):
    """The contact sheet's row, buttons' padding and spacing included, fits the panel (the last
    thumbnail was clipped: the layout left out the buttons' frame padding)."""
    cols, width = timeline.thumbnail_layout(avail, n, 320, spacing=8.0, padding=4.0)
    assert 1 <= cols <= n and 96 <= width <= 320
    assert cols * (width + 8) + (cols - 1) * 8 <= avail
    if cols < n:  # as many columns as fit
        assert (cols + 1) * (96 + 8) + cols * 8 > avail


def test_tag_labels_never_overlap():
    """Tags close together: each label at its anchor when free, else stacked clear of the others."""
    from vispose.gui.viewport import place_labels

    rng = np.random.default_rng(5)
    anchors = np.vstack([[[100.0, 100.0], [103.0, 101.0], [99.0, 98.0]], rng.uniform(0, 200, (40, 2))])
    sizes = np.column_stack([rng.uniform(40, 90, len(anchors)), np.full(len(anchors), 13.0)])
    at = place_labels(anchors, sizes)
    assert np.array_equal(at[0], anchors[0]) and np.all(at[:, 0] == anchors[:, 0])
    for i in range(len(at)):
        for j in range(i):
            apart = (
                at[i, 0] + sizes[i, 0] <= at[j, 0]
                or at[j, 0] + sizes[j, 0] <= at[i, 0]
                or at[i, 1] + sizes[i, 1] <= at[j, 1]
                or at[j, 1] + sizes[j, 1] <= at[i, 1]
            )
            assert apart, (i, j)
    assert np.abs(at[1, 1] - anchors[1, 1]) <= 2 * 14.0  # the second of the close three: next to it
