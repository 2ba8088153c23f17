"""The annotator's window: glfw + moderngl + imgui-bundle (docking), and its main loop.

:class:`AnnotatorApp` is :class:`vispose.gui.actions.Actions` plus a window: every action is a
method (scripts and tests call them), the panels (:mod:`vispose.gui.panels`) are functions of
the app's state, and the renderer only reads that state. ``run()`` is the interactive loop;
``render_frame()`` draws one frame (tests and the benchmark drive it), ``screenshot()`` reads
the window back with ``glReadPixels``.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.gui.actions import Actions
from vispose.gui.session import Session
from vispose.gui.shortcuts import SHORTCUTS
from vispose.gui.state import GuiState
from vispose.gui.timeline import pacing_wait
from vispose.gui.viewport import ViewTransform
from vispose.spherical import VirtualCamera

#: The renderer tessellates on the GPU: the window needs an OpenGL 4.1 core context.
GL_VERSION = (4, 1)
#: What shows where no window is (under the panels' own background colour).
CLEAR_COLOR = (0.08, 0.08, 0.09)
#: The idle loop draws at least this often (seconds) without input ...
IDLE_WAIT_S = 0.05
#: ... and this often while the consistency figure is measured in the background (its result,
#: like any input, wakes the loop at once).
MEASURING_WAIT_S = 0.25


def _imgui_key(name: str) -> Any:
    from imgui_bundle import imgui

    attr = f"_{name}" if name.isdigit() else name
    return getattr(imgui.Key, attr)


class AnnotatorApp(Actions):
    """The desktop annotator over one :class:`Session` (see the module docstring)."""

    def __init__(
        self,
        session: Session,
        state: GuiState | None = None,
        *,
        size: tuple[int, int] = (1600, 1000),
        title: str = "VisPose annotator",
        ini_path: str | Path | None = None,
        vsync: bool = False,
    ) -> None:
        super().__init__(session, state)
        self.size = size
        self.title = title
        self.ini_path = None if ini_path is None else str(ini_path)
        self.vsync = vsync
        self.window: Any = None
        self.ctx: Any = None
        self.impl: Any = None
        self.scene: Any = None
        self.frames_drawn = 0
        self.view: ViewTransform | None = None  # the viewport's view transform of the last frame
        self.viewport_origin = (0.0, 0.0)  # screen position of the viewport's content region
        self._layout_done = False
        self._key_table = [(sc, _imgui_key(sc.key)) for sc in SHORTCUTS]
        self.focus_lock: VirtualCamera | None = None  # virtual camera frozen while the gizmo is in use
        #: ((object, frame, zoom), the focus view's virtual camera)
        self.focus_follow: tuple[tuple[int, int, float], VirtualCamera] | None = None
        #: (frame image, view key, the focus view's resampled image)
        self.focus_image: tuple[NDArray[np.uint8], tuple[Any, ...], NDArray[np.uint8]] | None = None
        self.focus_view_camera: tuple[VirtualCamera, NDArray[np.float64]] | None = None  # what it shows
        self.menu_open = False  # the menu bar has a menu open (this frame / the last one)
        self.menu_was_open = False
        self.gizmo_op = "translate"
        self.gizmo_local = False
        self.export_path = str(session.path.with_name("annotations.json"))  # the CLI's default name
        self.last_frame_ms = 0.0
        #: Screen rectangles (x0, y0, x1, y1) of named widgets of the last frame (tests click them).
        self.widgets: dict[str, tuple[float, float, float, float]] = {}
        self._export_thread: threading.Thread | None = None
        self._wake_lock = threading.Lock()  # the window is not torn down during a wake-up
        self._capture = False
        self._captured: NDArray[np.uint8] | None = None

    # ------------------------------------------------------------------ window
    def open(self) -> None:
        """Create the window, the GL context, imgui and the scene."""
        import glfw
        import moderngl
        from imgui_bundle import imgui

        from vispose.gui.backend import AnnotatorRenderer
        from vispose.gui.scene import Scene

        self.window = _create_window(int(self.size[0]), int(self.size[1]), self.title)
        glfw.make_context_current(self.window)
        glfw.swap_interval(1 if self.vsync else 0)
        self.ctx = moderngl.create_context()
        imgui.create_context()
        io = imgui.get_io()
        io.config_flags |= imgui.ConfigFlags_.docking_enable
        io.set_ini_filename(self.ini_path)
        self.scene = Scene(self.ctx, self.session)
        self.impl = AnnotatorRenderer(self.window, self.scene.opaque_textures)
        glfw.set_window_close_callback(self.window, lambda _w: self._on_close_button())
        # a requested frame decoded: the idle loop (waiting for input) draws it at once
        self.session.prefetcher.on_ready = self._wake_loop

    def _wake_loop(self) -> None:
        """Wake the loop waiting for input (called from the decoding thread)."""
        import glfw

        with self._wake_lock:
            if self.window is not None:
                glfw.post_empty_event()

    def _on_close_button(self) -> None:
        import glfw

        glfw.set_window_should_close(self.window, False)
        self.request_quit()

    def close(self) -> None:
        """Release GL resources, destroy the window, stop the prefetch and measuring threads."""
        import glfw
        from imgui_bundle import imgui

        self.close_consistency_worker()
        if self.scene is not None:
            self.scene.release()
            self.scene = None
        if self.impl is not None:
            import OpenGL.GL as gl
            from OpenGL.error import GLError

            while gl.glGetError() != gl.GL_NO_ERROR:  # errors of earlier calls are not the backend's
                pass
            try:
                self.impl.shutdown()
            except GLError:
                pass
            imgui.destroy_context()
            self.impl = None
        if self.window is not None:
            with self._wake_lock:  # no wake-up from the decoding thread during the teardown
                self.session.prefetcher.on_ready = None
                glfw.destroy_window(self.window)
                glfw.terminate()
                self.window = None
        self.session.close()

    # ------------------------------------------------------------------ loop
    def run(self, max_frames: int | None = None) -> int:
        """The interactive loop; returns when the user quits (after the unsaved-changes prompt)."""
        if self.window is None:
            self.open()
        try:
            n = 0
            while not self.state.should_close:
                self.loop_iteration()
                n += 1
                if max_frames is not None and n >= max_frames:
                    break
        finally:
            self.session.tick(force=True)
        return 0

    def loop_iteration(self) -> None:
        """One pass of the interactive loop: take input, then draw a frame.

        Idle, it waits for input (without spinning the CPU), at most :data:`IDLE_WAIT_S`: an
        autosave falling due meanwhile is written within that, and a background result (a
        decoded frame, a consistency figure) wakes it at once. Idle includes the seconds after an
        edit while autosave is pending, and while the figure is measured in the background it
        waits up to :data:`MEASURING_WAIT_S`: redrawing an unchanged window would take the cores
        that measure needs. Playing or dragging, it draws continuously, and when the next
        playback step falls due before another frame could be drawn it waits for that moment
        first, so each step reaches the screen one frame time after it is due (steady
        intervals), not up to a frame time late (a frame takes ~50 ms on llvmpipe).
        """
        import glfw

        playing = self.state.playback.playing
        busy = playing or self.state.drag is not None
        if playing:
            wait = pacing_wait(self.clock.time_to_next(self.session.clock()), self.last_frame_ms / 1000.0)
            if wait > 0.0:
                time.sleep(wait)
        if busy or self.frames_drawn < 3:
            glfw.poll_events()
        else:  # idle: do not spin the CPU
            glfw.wait_events_timeout(MEASURING_WAIT_S if self.consistency_measuring() else IDLE_WAIT_S)
        self.render_frame(poll=False)

    def render_frame(self, *, poll: bool = True) -> None:
        """Process input and draw one frame (the panels, the viewport, the prompts)."""
        import glfw
        from imgui_bundle import imgui, imguizmo

        from vispose.gui import panels

        t0 = time.perf_counter()
        if poll:
            glfw.poll_events()
        now = self.session.clock()
        self.advance_playback(now)
        self.session.tick()
        self.consistency_tick()  # stale figures measured again in the background
        if self._export_thread is not None and not self._export_thread.is_alive():
            self._export_done()
        self.impl.process_inputs()
        imgui.new_frame()
        imguizmo.im_guizmo.begin_frame()
        if self.scene is not None:
            self.scene.busy = False
        panels.draw_all(self)
        if not imgui.get_io().want_text_input and self.state.prompt is None:  # a prompt waits for its answer
            self._dispatch_keys()
        imgui.render()
        io = imgui.get_io()
        fb = (
            int(io.display_size.x * io.display_framebuffer_scale.x),
            int(io.display_size.y * io.display_framebuffer_scale.y),
        )
        self.ctx.screen.use()
        self.ctx.viewport = (0, 0, *fb)
        self.ctx.clear(*panels.screen_color(CLEAR_COLOR))
        self.impl.render(imgui.get_draw_data())
        if self._capture:
            self._capture = False
            self._read_back()
        glfw.swap_buffers(self.window)
        self.frames_drawn += 1
        self.last_frame_ms = (time.perf_counter() - t0) * 1000

    def _dispatch_keys(self) -> None:
        from imgui_bundle import imgui

        io = imgui.get_io()
        mods = frozenset(m for m, on in (("ctrl", io.key_ctrl), ("shift", io.key_shift), ("alt", io.key_alt)) if on)
        menu = self.menu_open or self.menu_was_open
        for sc, key in self._key_table:
            if not imgui.is_key_pressed(key, sc.repeat):
                continue
            if menu and sc.keys == "escape":  # Escape closes the open menu, nothing else
                return
            if sc.mods == mods:
                self.call(sc.action, *sc.args)
                return
            if sc.fine_with_shift and mods == sc.mods | {"shift"}:
                self.call(sc.action, *sc.args, fine=True)
                return

    def call(self, action: str, *args: Any, **kwargs: Any) -> Any:
        """Run an action by name (what a key binding does); errors go to the status line."""
        fn = getattr(self, action)
        try:
            return fn(*args, **kwargs)
        except VisposeError as exc:
            self.say(str(exc))
            return None

    # ------------------------------------------------------------------ export
    def export(self, out_path: str | Path, *, wait: bool = True, **options: Any) -> Path:
        """The COCO export of ``vispose export``, run in a worker thread (it renders with its own
        headless context, so the window's context stays current here). ``wait=False`` returns at
        once; the status line reports the result."""
        from vispose.export import export_coco

        snapshot = self.project.copy()
        out = Path(out_path)
        self._export_result: dict[str, Any] = {}

        def work() -> None:
            try:
                self._export_result["summary"] = export_coco(snapshot, out, **options)
            except Exception as exc:  # reported on the status line / re-raised when waiting
                self._export_result["error"] = exc

        self._export_thread = threading.Thread(target=work, name="vispose-export", daemon=True)
        self._export_thread.start()
        self.say(f"exporting {out.name} ...")
        if wait:
            self._export_thread.join()
            self._export_done()
            err = self._export_result.get("error")
            if err is not None:
                raise err
        return out

    def _export_done(self) -> None:
        err = self._export_result.get("error")
        if err is not None:
            self.say(f"export failed: {err}")
        else:
            summary = self._export_result.get("summary")
            self.say(
                f"exported {getattr(summary, 'annotations', 0)} annotations of {getattr(summary, 'frames', 0)} frames to {getattr(summary, 'out_path', '')}"
            )
        self._export_thread = None

    def _refine_renderer(self) -> Any:
        """Refinement draws in the window's context (a second, headless one would take it over)."""
        if self.ctx is None:
            return None
        if getattr(self, "_refiner_renderer", None) is None:
            from vispose.render import Renderer

            self._refiner_renderer = Renderer(self.session.camera, self.ctx, tolerance_px=0.25)
        return self._refiner_renderer

    # ------------------------------------------------------------------ actions needing the view
    def zoom_pixel(self) -> None:
        """One image pixel per screen pixel, about the mouse (or the viewport centre)."""
        from imgui_bundle import imgui

        from vispose.gui.viewport import zoom_about

        if self.view is None:
            return
        mx, my = imgui.get_io().mouse_pos
        x, y = mx - self.viewport_origin[0], my - self.viewport_origin[1]
        w, h = self.view.view_size
        if not (0 <= x < w and 0 <= y < h):
            x, y = w / 2, h / 2
        zoom, center = zoom_about(self.view, (x, y), 1.0 / self.view.zoom)
        self.state.view.zoom, self.state.view.center_uv, self.state.view.fit = zoom, center, False

    def select_at(self, screen_xy: tuple[float, float]) -> int:
        """Select the object under a viewport position (id-buffer pick); returns its id or 0."""
        T_cam = self.world_T_cam()
        if self.scene is None or self.view is None or T_cam is None:
            return 0
        objs = self.scene.render_objects(self.state, self.frame_name())
        picked = self.scene.pick(self.view, screen_xy, T_cam, objs)
        if picked:
            self.state.selected = picked
            self.say(f"selected {self.project.instance(picked).name}")
        return picked

    def screenshot(self) -> NDArray[np.uint8]:
        """Draw one frame and return it as an RGB ``(H, W, 3)`` uint8 image (row 0 at the top),
        read with ``glReadPixels`` from the back buffer just before it is shown."""
        self._capture = True
        self.render_frame()
        img, self._captured = self._captured, None
        assert img is not None
        return img

    def _read_back(self) -> None:
        import glfw
        import OpenGL.GL as gl

        w, h = glfw.get_framebuffer_size(self.window)
        gl.glBindFramebuffer(gl.GL_READ_FRAMEBUFFER, 0)
        gl.glReadBuffer(gl.GL_BACK)
        gl.glPixelStorei(gl.GL_PACK_ALIGNMENT, 1)
        data = gl.glReadPixels(0, 0, w, h, gl.GL_RGB, gl.GL_UNSIGNED_BYTE)
        img = np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3)
        self._captured = np.ascontiguousarray(img[::-1])

    def window_rect(self, title: str) -> tuple[float, float, float, float] | None:
        """Screen rectangle ``(x0, y0, x1, y1)`` of a panel (``"Viewport"``, ``"Focus view"``, ...)
        as of the last frame, or None when it is not shown."""
        from imgui_bundle import imgui

        win = imgui.internal.find_window_by_name(title)
        if win is None or not win.was_active:
            return None
        return (float(win.pos.x), float(win.pos.y), float(win.pos.x + win.size.x), float(win.pos.y + win.size.y))

    def image_to_window(self, uv: Any) -> NDArray[np.float64]:
        """Window positions ``(N, 2)`` of image pixels (for tests and overlays)."""
        if self.view is None:
            raise VisposeError("the viewport has not been drawn yet")
        return self.view.image_to_screen(uv) + np.asarray(self.viewport_origin)


def _create_window(width: int, height: int, title: str) -> Any:
    """A window with an OpenGL 4.1 core context (no depth or stencil buffer: imgui draws without
    them and the renderer uses its own targets). GLFW's own complaints are not printed as
    warnings: a failure is one :class:`VisposeError` carrying GLFW's description."""
    import glfw

    reporting, glfw.ERROR_REPORTING = glfw.ERROR_REPORTING, "ignore"
    try:
        if not glfw.init():
            raise VisposeError(
                f"could not initialise GLFW (no display?): {_glfw_error()}", hint="set DISPLAY, or run under Xvfb"
            )
        glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, GL_VERSION[0])
        glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, GL_VERSION[1])
        glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
        glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
        glfw.window_hint(glfw.DEPTH_BITS, 0)
        glfw.window_hint(glfw.STENCIL_BITS, 0)
        window = glfw.create_window(width, height, title, None, None)
        if not window:
            reason = _glfw_error()
            glfw.terminate()
            raise VisposeError(
                f"could not open an OpenGL {GL_VERSION[0]}.{GL_VERSION[1]} window ({reason})",
                hint="install Mesa (libgl1-mesa-dri) or a GPU driver offering OpenGL 4.1",
            )
        return window
    finally:
        glfw.ERROR_REPORTING = reporting


def _glfw_error() -> str:
    import glfw

    _, description = glfw.get_error()
    if isinstance(description, bytes):
        description = description.decode(errors="replace")
    return str(description or "no reason given")


__all__ = ["GL_VERSION", "IDLE_WAIT_S", "MEASURING_WAIT_S", "AnnotatorApp"]
