"""The annotator in a real window under Xvfb, driven by real X input events (xdotool).

Opens a small sequence, presses keys, drags with the mouse, clicks widgets; checks the pose
changed as intended, undo restores it, autosave wrote it, crash recovery restores it, and a
screenshot (glReadPixels) shows the outline where the model projects.
"""

from __future__ import annotations

import json
import math
import subprocess
import time

import numpy as np
import pytest
from gui_fixtures import make_sequence, xvfb_display
from skips import xvfb_or_skip

from vispose.transforms import invert_T

pytestmark = [pytest.mark.gui, pytest.mark.gl, pytest.mark.slow]

xvfb_or_skip(allow_module_level=True)


class Driver:
    """Real input through the X server: xdotool moves the pointer and presses keys; the app's
    glfw callbacks receive them as from a person."""

    def __init__(self, app):
        import glfw

        self.app = app
        self.origin = glfw.get_window_pos(app.window)

    def pump(self, n: int = 3) -> None:
        for _ in range(n):
            self.app.render_frame()

    def xdo(self, *args: str) -> None:
        subprocess.run(["xdotool", *args], check=True, timeout=10)
        time.sleep(0.03)  # let the X server deliver the events
        self.pump(3)

    def move(self, x: float, y: float) -> None:
        self.xdo("mousemove", str(int(round(self.origin[0] + x))), str(int(round(self.origin[1] + y))))

    def key(self, combo: str) -> None:
        self.xdo("key", combo)

    def click_widget(self, name: str) -> None:
        x0, y0, x1, y1 = self.app.widgets[name]
        self.move((x0 + x1) / 2, (y0 + y1) / 2)
        self.xdo("click", "1")

    def drag(self, a: tuple[float, float], b: tuple[float, float], button: str = "1", hold: str | None = None) -> None:
        self.move(*a)
        if hold:
            self.xdo("keydown", hold)
        self.xdo("mousedown", button)
        for t in (0.25, 0.5, 0.75, 1.0):
            self.move(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]))
        self.xdo("mouseup", button)
        if hold:
            self.xdo("keyup", hold)


def _centre_uv(app, iid: int) -> np.ndarray:
    T_cam = app.world_T_cam()
    c = (invert_T(T_cam) @ app.project.instance(iid).world_T_obj)[:3, 3]
    return app.session.camera.project(c[None])[0]


def _green_pixels(img: np.ndarray) -> np.ndarray:
    rgb = img.astype(np.int32)
    mask = (rgb[:, :, 1] - np.maximum(rgb[:, :, 0], rgb[:, :, 2])) > 70
    ys, xs = np.nonzero(mask)
    return np.c_[xs, ys]


@pytest.fixture(scope="module")
def display():
    with xvfb_display(1600, 1200) as d:
        yield d


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    return make_sequence(tmp_path_factory.mktemp("guiwin"), n_frames=5, size=(640, 512), with_tags=True)


def _open(seq):
    from vispose.gui.app import AnnotatorApp
    from vispose.gui.session import open_session

    session = open_session(seq.project, autosave_delay=0.3)
    app = AnnotatorApp(session, size=(1280, 900))
    app.open()
    drv = Driver(app)
    drv.pump(4)
    session.prefetcher.wait_for(app.state.frame)
    drv.pump(4)
    return app, drv


def test_edit_undo_autosave_screenshot_and_recovery(display, seq):
    from vispose.gui import autosave
    from vispose.project import load_project

    app, drv = _open(seq)
    try:
        iid = app.state.selected
        assert iid is not None
        T0 = np.array(app.project.instance(iid).world_T_obj)

        # the screenshot shows the outline where the model projects
        verts = app.box_vertices(app.project.instance(iid).model)
        T = invert_T(app.world_T_cam()) @ T0
        uv = app.session.camera.project(verts @ T[:3, :3].T + T[:3, 3])
        win = app.image_to_window(uv)
        lo, hi = win.min(axis=0), win.max(axis=0)
        green = _green_pixels(app.screenshot())
        vx0, vy0 = app.viewport_origin
        vw, vh = app.view.view_size
        in_view = green[
            (green[:, 0] >= vx0) & (green[:, 0] < vx0 + vw) & (green[:, 1] >= vy0) & (green[:, 1] < vy0 + vh)
        ]
        assert len(in_view) > 40
        assert np.all(in_view >= lo - 3) and np.all(in_view <= hi + 3)
        assert np.allclose(in_view.min(axis=0), lo, atol=4) and np.allclose(in_view.max(axis=0), hi, atol=4)

        # keyboard nudge: "d" moves +x in the camera frame by the coarse step
        vc = (vx0 + vw / 2, vy0 + vh / 2)
        drv.move(*vc)
        drv.key("d")
        T1 = np.array(app.project.instance(iid).world_T_obj)
        step = app.state.edit.coarse_translation
        assert np.allclose(T1[:3, 3] - T0[:3, 3], step * app.world_T_cam()[:3, 0], atol=1e-9)
        drv.key("shift+d")  # fine step
        T2 = np.array(app.project.instance(iid).world_T_obj)
        assert np.allclose(T2[:3, 3] - T1[:3, 3], app.state.edit.fine_translation * app.world_T_cam()[:3, 0], atol=1e-9)
        drv.key("ctrl+z")
        drv.key("ctrl+z")
        assert np.allclose(app.project.instance(iid).world_T_obj, T0)
        drv.key("ctrl+shift+z")
        assert np.allclose(app.project.instance(iid).world_T_obj, T1)
        drv.key("ctrl+z")

        # a click on the object selects it (id-buffer pick); Escape clears the selection
        uv0 = _centre_uv(app, iid)
        start = tuple(app.image_to_window([uv0])[0])
        drv.key("Escape")
        assert app.state.selected is None
        drv.move(vx0 + 5, vy0 + vh - 5)
        drv.xdo("click", "1")  # on the background: nothing picked
        assert app.state.selected is None
        drv.move(*start)
        drv.xdo("click", "1")
        assert app.state.selected == iid
        assert len(app.session.stack) == 0  # a click is not an edit

        # mouse drag on the object slides it in the image by the drag / zoom
        drv.drag(start, (start[0] + 60, start[1] + 20))
        uv1 = _centre_uv(app, iid)
        assert np.allclose(uv1 - uv0, np.array([60, 20]) / app.view.zoom, atol=2.0 / app.view.zoom)
        assert len(app.session.stack) == 1  # the whole drag is one undo step
        drv.key("ctrl+z")
        assert np.allclose(app.project.instance(iid).world_T_obj, T0)

        # ctrl + drag turns it about its centre
        drv.drag(start, (start[0] + 50, start[1]), hold="ctrl")
        T3 = np.array(app.project.instance(iid).world_T_obj)
        assert np.allclose(T3[:3, 3], T0[:3, 3], atol=1e-9)
        angle = math.degrees(math.acos(np.clip((np.trace(T3[:3, :3] @ T0[:3, :3].T) - 1) / 2, -1, 1)))
        assert 10 < angle < 30

        # the gizmo in the focus view: dragging its centre moves the object in the view plane
        drv.key("ctrl+z")
        assert np.allclose(app.project.instance(iid).world_T_obj, T0)
        drv.pump(3)
        fx0, fy0, fx1, fy1 = app.widgets["focus:image"]
        fc = ((fx0 + fx1) / 2, (fy0 + fy1) / 2)
        drv.drag(fc, (fc[0] + 40, fc[1]))
        Tg = np.array(app.project.instance(iid).world_T_obj)
        moved_cam = invert_T(app.world_T_cam())[:3, :3] @ (Tg[:3, 3] - T0[:3, 3])
        assert np.linalg.norm(Tg[:3, 3] - T0[:3, 3]) > 1e-3 and moved_cam[0] > 0  # to the right
        assert np.allclose(Tg[:3, :3], T0[:3, :3], atol=1e-5)
        assert len(app.session.stack) == 1  # one gizmo gesture, one undo step
        drv.key("ctrl+z")
        drv.drag(start, (start[0] + 50, start[1]), hold="ctrl")
        assert np.allclose(app.project.instance(iid).world_T_obj, T3)

        # a widget click: "+z" of the move buttons, in the world frame
        app.show_panel("pose")
        drv.pump(2)
        drv.click_widget("pose:frame:world")
        assert app.state.edit.frame == "world"
        drv.click_widget("pose:move+z")
        T4 = np.array(app.project.instance(iid).world_T_obj)
        assert np.allclose(T4[:3, 3] - T3[:3, 3], [0, 0, step], atol=1e-9)

        # autosave wrote it within the delay, to the recovery file, atomically
        assert app.session.autosaver.pending
        t_edit, t_end = time.monotonic(), time.monotonic() + 3.0
        while time.monotonic() < t_end and app.session.autosaver.pending:
            drv.pump(1)
        assert not app.session.autosaver.pending and time.monotonic() - t_edit < 3.0
        rec = autosave.load_recovery(seq.project)
        assert np.allclose(rec.instance(iid).world_T_obj, T4, atol=1e-9)
        assert np.allclose(load_project(seq.project).instance(iid).world_T_obj, T0)  # not saved yet
    finally:
        app.close()  # like a crash: unsaved, the recovery file stays

    # a new session finds the recovery file and offers it; clicking "Restore" brings the work back
    app, drv = _open(seq)
    try:
        assert app.state.prompt is not None and app.state.prompt.kind == "recover"
        drv.pump(2)
        drv.click_widget("prompt:recover")
        assert app.state.prompt is None
        assert np.allclose(app.project.instance(iid).world_T_obj, T4, atol=1e-9)
        assert app.session.dirty
        # quitting asks about the unsaved work; "Save and quit" saves and removes the recovery file
        vx0, vy0 = app.viewport_origin
        drv.move(vx0 + 50, vy0 + 50)
        drv.key("ctrl+q")
        assert app.state.prompt is not None and app.state.prompt.kind == "quit"
        drv.pump(2)
        drv.click_widget("prompt:save")
        assert app.state.should_close
        saved = json.loads(seq.project.read_text())
        assert saved  # valid JSON
        assert np.allclose(load_project(seq.project).instance(iid).world_T_obj, T4, atol=1e-9)
        assert not autosave.recovery_path(seq.project).exists()
    finally:
        app.close()


def test_timeline_keys_play_and_review_flags(display, seq):
    app, drv = _open(seq)
    try:
        vx0, vy0 = app.viewport_origin
        drv.move(vx0 + 40, vy0 + 40)
        f0 = app.state.frame
        drv.key("Right")
        assert app.state.frame == f0 + 1
        drv.key("x")  # exclude this frame
        name = app.frame_name()
        assert app.project.is_frame_excluded(name)
        drv.key("Left")
        drv.key("Next")  # page down: next flagged frame
        assert app.frame_name() == name
        drv.key("ctrl+z")
        assert not app.project.is_frame_excluded(name)
        # play at 10 fps for a moment: frames advance, decoded at reduced size while playing
        app.state.playback.fps = 10.0
        drv.key("space")
        assert app.state.playback.playing
        t_end = time.monotonic() + 5.0
        seen = [app.state.frame]
        while time.monotonic() < t_end and len(set(seen)) < 3:
            drv.pump(1)
            seen.append(app.state.frame)
        drv.key("space")
        assert not app.state.playback.playing
        assert len(set(seen)) >= 3
        assert any(k[1] <= 0.5 for k in app.session.prefetcher._cache)  # reduced while playing
        # the wheel zooms about the cursor, Home fits again; Shift + wheel moves along the ray
        z0 = app.view.zoom
        drv.move(vx0 + 200, vy0 + 150)
        drv.xdo("click", "4")
        assert app.state.view.zoom > z0 * 1.1 and not app.state.view.fit
        drv.key("Home")
        assert app.state.view.fit
        drv.pump(2)
        iid = app.state.selected
        T_before = np.array(app.project.instance(iid).world_T_obj)
        r0 = np.linalg.norm((invert_T(app.world_T_cam()) @ T_before)[:3, 3])
        drv.xdo("keydown", "shift", "click", "4", "keyup", "shift")
        T_after = np.array(app.project.instance(iid).world_T_obj)
        r1 = np.linalg.norm((invert_T(app.world_T_cam()) @ T_after)[:3, 3])
        assert r1 == pytest.approx(r0 * 1.02, rel=1e-6)  # one click: 2 % of the range, away
        drv.key("ctrl+z")
        assert np.allclose(app.project.instance(iid).world_T_obj, T_before)

        # boxes and the tag-SLAM overlay (detected corners and their reprojection) are drawn
        drv.key("b")
        assert app.state.view.show_boxes
        assert app.session.tags is not None
        (obs,) = app.session.tags.observations(app.state.frame, app.world_T_cam(), app.session.camera)
        assert abs(obs.rms_px() - 0.75) < 0.01  # one corner 1.5 px off: sqrt(1.5^2 / 4)
        img = app.screenshot()
        ring = app.image_to_window(obs.detected_uv[1:2])[0]
        patch = img[int(ring[1]) - 6 : int(ring[1]) + 7, int(ring[0]) - 6 : int(ring[0]) + 7].astype(int)
        yellowish = (patch[:, :, 0] > 180) & (patch[:, :, 1] > 150) & (patch[:, :, 2] < 120)
        assert yellowish.sum() >= 4  # the corner ring
        # the contact sheet shows frames spread over the sequence with the current pose; a click
        # on a thumbnail goes to that frame, P pins the current frame
        app.show_panel("contact")
        app.state.contact.count = 3
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and not all(f"contact:{i}" in app.widgets for i in (0, 2, 4)):
            drv.pump(1)
        assert {k for k in app.widgets if k.startswith("contact:")} == {"contact:0", "contact:2", "contact:4"}
        sheet = app.window_rect("Contact sheet")
        assert sheet is not None
        from imgui_bundle import imgui

        right = sheet[2] - imgui.get_style().scrollbar_size  # clear of a scrollbar, were there one
        assert all(app.widgets[f"contact:{i}"][2] <= right for i in (0, 2, 4)), (sheet, app.widgets)
        drv.click_widget("contact:4")
        assert app.state.frame == 4
        drv.key("p")
        assert app.state.contact.pinned == [4]
        # the export button's action: the same COCO export as `vispose export`, in a worker thread
        out = seq.root / "coco.json"
        app.export(out)
        coco = json.loads(out.read_text())
        assert len(coco["images"]) == 5 and len(coco["annotations"]) >= 4
        drv.pump(2)  # the window's context is still current and drawing
        # help panel lists every binding; the status bar names frame, object, step and edit frame
        drv.key("F1")
        assert app.state.panels["help"]
        status = app.status_line()
        for word in ("frame", "object", "step", "edit frame"):
            assert word in status
    finally:
        app.session.autosaver.saved()
        app.close()


def test_lock_add_at_click_point_pairs_and_refine_key(display, seq):
    """Issue 19: Ctrl+L locks against stray keys; "Add at click" drops a model on the tag's
    plane under the click; point pairs are picked in the focus view and the viewport; R refines
    as one undo step."""
    app, drv = _open(seq)
    try:
        iid = app.state.selected
        assert iid is not None
        T0 = np.array(app.project.instance(iid).world_T_obj)
        # the depth check shows the selection from several spread frames, redrawn after an edit
        app.state.raise_panels.append("depth")
        drv.pump(8)

        def views() -> list[str]:
            return sorted(k for k in app.widgets if k.startswith("depth:") and k != "depth:measure")

        t_end = time.monotonic() + 10.0  # its frames decode in the background (slower under load)
        while len(views()) < 4 and time.monotonic() < t_end:
            drv.pump(1)
        assert len(views()) >= 4, views()
        keys = {k: layer.key for k, layer in app._depth_layers.items()}
        drv.move(*_viewport_centre(app))
        drv.key("d")
        drv.pump(8)
        assert all(app._depth_layers[k].key != v for k, v in keys.items() if k in app._depth_layers)
        app.undo()
        # after clicking a widget, Tab changes the edit frame and the nudge keys still move the
        # object (no field takes the keyboard focus)
        drv.click_widget("objects:lock")
        drv.click_widget("objects:lock")
        assert not app.project.instance(iid).locked
        frame_before = app.state.edit.frame
        drv.key("Tab")
        assert app.state.edit.frame != frame_before
        drv.move(*_viewport_centre(app))
        drv.key("d")
        assert not np.array_equal(app.project.instance(iid).world_T_obj, T0)
        assert not imgui_wants_text()
        app.undo()
        drv.key("ctrl+l")
        assert app.project.instance(iid).locked
        drv.key("d")
        assert np.array_equal(app.project.instance(iid).world_T_obj, T0) and "locked" in app.state.status
        drv.key("ctrl+l")
        assert not app.project.instance(iid).locked

        # Add at click: on the plane of tag 5, its base on the plane under the clicked pixel
        tags = app.tag_map()
        assert tags is not None and 5 in tags.world_T_tag
        T_tag = tags.world_T_tag[5]
        uv = app.session.camera.project((invert_T(app.world_T_cam()) @ T_tag)[:3, 3][None])[0]
        n_before = len(app.project.instances)
        drv.click_widget("objects:add_at_click")
        assert app.state.add_model is not None
        xy = app.image_to_window(uv[None])[0]
        drv.move(*xy)
        drv.xdo("click", "1")
        assert len(app.project.instances) == n_before + 1, app.state.status
        new = app.state.selected
        T_new = app.project.instance(new).world_T_obj
        up = T_new[:3, :3] @ np.array([0.0, 1.0, 0.0])
        assert abs(abs(float(up @ T_tag[:3, 2])) - 1.0) < 1e-6
        app.undo()
        assert len(app.project.instances) == n_before
        app.select(iid)
        drv.pump(3)

        # point pairs: a model vertex in the focus view, then a pixel in the viewport
        drv.click_widget("objects:place_points")
        assert app.state.place is not None
        drv.pump(5)  # the layout settles (the Objects panel grew)
        fx0, fy0, fx1, _ = app.widgets["focus:image"]
        vcam, world_T_virt = app.focus_view_camera
        verts = np.asarray(app.session.mesh(app.project.instance(iid).model).vertices)
        virt_T_obj = invert_T(world_T_virt) @ T0
        fuv, ok = vcam.camera.project_valid(verts @ virt_T_obj[:3, :3].T + virt_T_obj[:3, 3])
        size = fx1 - fx0
        ok &= (fuv[:, 0] > 10) & (fuv[:, 0] < size - 10) & (fuv[:, 1] > 10) & (fuv[:, 1] < size - 10)
        dist = np.where(ok, np.hypot(fuv[:, 0] - size / 2, fuv[:, 1] - size / 2), -1.0)
        target = fuv[int(np.argmax(dist))]  # the vertex farthest from the gizmo at the centre
        drv.move(fx0 + target[0], fy0 + target[1])
        drv.xdo("click", "1")
        assert app.state.place.pending_obj is not None, app.state.status
        drv.move(*_viewport_centre(app))
        drv.xdo("click", "1")
        assert len(app.state.place.clicks) == 1 and app.state.place.pending_obj is None
        drv.click_widget("objects:place_done")
        assert app.state.place is None

        # R refines the selection as one undo step
        n_undo = len(app.session.stack)
        drv.move(*_viewport_centre(app))
        drv.key("r")
        assert "refined" in app.state.status or "not fully in view" in app.state.status, app.state.status
        if "refined" in app.state.status:
            assert len(app.session.stack) == n_undo + 1 and app.session.stack.undo_label() == "refine"
            app.undo()
            assert np.allclose(app.project.instance(iid).world_T_obj, T0)
    finally:
        app.close()


def imgui_wants_text() -> bool:
    from imgui_bundle import imgui

    return bool(imgui.get_io().want_text_input)


def _viewport_centre(app) -> tuple[float, float]:
    vx0, vy0 = app.viewport_origin
    vw, vh = app.view.view_size
    return vx0 + vw / 2, vy0 + vh / 2


def test_docked_panels_take_their_background_from_the_clear(display, seq):
    """Docked panels draw no background of their own (the window is cleared to their colour,
    one blended full-window fill less), so they look as they did; a floating panel keeps its
    own, over whatever lies under it."""
    from imgui_bundle import imgui

    from vispose.gui.app import CLEAR_COLOR
    from vispose.gui.panels import screen_color

    app, drv = _open(seq)
    try:
        assert app.session.prefetcher.on_ready is not None  # a decoded frame wakes the idle loop
        if app.state.prompt is not None:  # an earlier case's autosave: its modal dims the window
            app.answer_recovery("discard")
            drv.pump(2)
        expect = np.round(255 * np.array(screen_color(CLEAR_COLOR))).astype(int)
        rect = app.window_rect("Objects")
        assert rect is not None
        img = app.screenshot().astype(int)
        x0, y0, x1, y1 = (int(v) for v in rect)
        # the panel's most common colour is its background, between and under its widgets
        colours, counts = np.unique(img[y0 + 30 : y1 - 4, x0 + 4 : x1 - 4].reshape(-1, 3), axis=0, return_counts=True)
        assert np.abs(colours[np.argmax(counts)] - expect).max() <= 1
        assert counts.max() > 0.3 * counts.sum()
        # the Help panel undocked, floating over the viewport: its own background hides the frame
        app.show_panel("help")
        drv.pump(3)
        imgui.internal.dock_builder_dock_window("Help", 0)
        drv.pump(2)
        vx, vy = app.viewport_origin
        imgui.set_window_pos("Help", (vx + 20, vy + 20))
        imgui.set_window_size("Help", (300, 260))
        drv.pump(3)
        help_rect = app.window_rect("Help")
        assert help_rect is not None
        img = app.screenshot().astype(int)
        hx0, hy0, hx1, hy1 = (int(v) for v in help_rect)
        bg = imgui.get_style().color_(imgui.Col_.window_bg)
        own = np.round(255 * np.array([bg.x, bg.y, bg.z]) * bg.w + 255 * np.array(CLEAR_COLOR) * (1 - bg.w))
        # mostly its background colour between the lines of text, not the (noisy) frame under it
        inside = np.all(np.abs(img[hy0 + 30 : hy1 - 4, hx0 + 4 : hx1 - 16] - own) <= 1, axis=2)
        under = np.all(np.abs(img[hy1 + 20 : hy1 + 120, hx0 + 60 : hx1 - 16] - own) <= 1, axis=2)
        assert inside.mean() > 0.5 and under.mean() < 0.05, (inside.mean(), under.mean())
        # the plain frame (underlay) is uploaded only when shown: not while the composite covers
        # the view, but on a frame without a camera pose, where it is all there is
        assert app.scene.underlay.texture is None
        app.state.panels["help"] = False
        app.session.inputs.world_T_cam[2] = None
        app.goto(2)
        app.session.prefetcher.wait_for(2)
        drv.pump(4)
        key = app.scene.underlay.key
        assert app.scene.underlay.texture is not None and key is not None and key[0][0] == 2
        vx0, vy0 = (int(v) for v in app.viewport_origin)
        vw, vh = (int(v) for v in app.view.view_size)
        shown = app.screenshot()[vy0 + vh // 3 : vy0 + 2 * vh // 3, vx0 + vw // 3 : vx0 + 2 * vw // 3]
        assert shown.std() > 8  # the (noisy) frame, not an empty panel (0)
    finally:
        app.close()
    assert app.session.prefetcher.on_ready is None  # no wake-up of a window that is gone


def test_consistency_measured_in_the_background_while_drawing(display, seq):
    """In the real window (GLX) the consistency worker's headless (EGL) context in its own
    thread measures the selection, and again after a move, while frames keep being drawn (#27
    item 2); the figure is stale meanwhile and fresh after."""
    app, drv = _open(seq)
    try:
        if app.state.prompt is not None:  # an earlier case's autosave
            app.answer_recovery("discard")
            drv.pump(2)
        sel = app.state.selected
        assert sel is not None

        def until_fresh(limit_s: float = 30.0) -> int:
            n0, t0 = app.frames_drawn, time.monotonic()
            while app.consistency_lines(sel)[2] and time.monotonic() - t0 < limit_s:
                app.render_frame()
            return app.frames_drawn - n0

        assert until_fresh() > 3 and not app.consistency_lines(sel)[2]  # drawn on while it measured
        T = np.array(app.project.instance(sel).world_T_obj)
        T[0, 3] += 0.01
        app.set_pose(sel, T)
        assert app.consistency_lines(sel)[2]  # stale the moment it moved
        assert until_fresh() > 3
        m = app.measured(sel)
        assert m is not None and np.array_equal(m.world_T_obj, T) and "offset" in app.consistency_lines(sel)[0]
    finally:
        app.close()


def test_help_text_wraps_inside_a_narrow_panel(display, seq):
    """#27 item 7: the Help panel's descriptions wrap inside it however narrow it is (they ran
    past its right edge and were cut off)."""
    from imgui_bundle import imgui

    app, drv = _open(seq)
    try:
        if app.state.prompt is not None:  # an earlier case's autosave
            app.answer_recovery("discard")
            drv.pump(2)
        app.show_panel("help")
        drv.pump(3)
        imgui.internal.dock_builder_dock_window("Help", 0)
        drv.pump(2)
        imgui.set_window_pos("Help", (40.0, 60.0))
        imgui.set_window_size("Help", (260.0, 700.0))
        drv.pump(4)
        rect = app.window_rect("Help")
        assert rect is not None
        rows = [r for k, r in app.widgets.items() if k.startswith("help:")]
        shown = [r for r in rows if r[1] >= rect[1] and r[3] <= rect[3]]  # on screen, not scrolled away
        assert len(rows) > 20 and len(shown) > 5
        assert all(r[2] <= rect[2] + 0.5 for r in shown), (rect, max(r[2] for r in shown))
        line = imgui.get_text_line_height()
        assert any(r[3] - r[1] > 1.5 * line for r in shown)  # the long ones wrapped onto more lines
    finally:
        app.close()
