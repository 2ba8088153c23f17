"""What the panels use of the annotator: :class:`PanelApp`, the type of their ``app`` argument.

The panels (:mod:`vispose.gui.panels`, :mod:`vispose.gui.focus_view`) are functions of the
annotator's state, drawn by :class:`vispose.gui.app.AnnotatorApp`, which imports them. Typing
them with that class would make the panels import the window that imports them (an import
cycle), so they name this protocol instead; ``AnnotatorApp`` satisfies it (mypy checks that where
the app hands itself to :func:`vispose.gui.panels.draw_all`). Members are the state the panels
read and write, and the actions they call directly (the others go through :meth:`call` by name).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

from vispose.typing import F64, U8

if TYPE_CHECKING:
    from vispose.gui.scene import Scene
    from vispose.gui.session import Session
    from vispose.gui.state import GuiState, MeasuredConsistency
    from vispose.gui.timeline import PlaybackClock
    from vispose.gui.viewport import ViewTransform
    from vispose.project import AnnotationProject
    from vispose.project.placing import TagMap
    from vispose.spherical import VirtualCamera

#: A screen rectangle ``(x0, y0, x1, y1)`` (pixels of the window).
Rect = tuple[float, float, float, float]


class PanelApp(Protocol):
    """The annotator as its panels see it (see the module docstring)."""

    session: Session
    state: GuiState
    #: The window's scene (GL textures, caches); set when the window opens, before any panel draws.
    scene: Scene
    clock: PlaybackClock
    #: The viewport's view transform of the last frame (None before it is drawn).
    view: ViewTransform | None
    #: Screen position of the viewport's content region.
    viewport_origin: tuple[float, float]
    #: Screen rectangles of named widgets of the last frame (tests click them).
    widgets: dict[str, Rect]
    frames_drawn: int
    ini_path: str | None
    _layout_done: bool
    export_path: str
    menu_open: bool
    menu_was_open: bool
    #: The focus view: its operation ("translate" / "rotate"), local axes, the virtual camera
    #: frozen while the gizmo is used, the one following ``((object, frame, zoom), camera)``,
    #: the resampled image ``(frame image, view key, image)`` and what it shows ``(camera, world_T_virt)``.
    gizmo_op: str
    gizmo_local: bool
    focus_lock: VirtualCamera | None
    focus_follow: tuple[tuple[int, int, float], VirtualCamera] | None
    focus_image: tuple[U8, tuple[Any, ...], U8] | None
    focus_view_camera: tuple[VirtualCamera, F64] | None

    @property
    def project(self) -> AnnotationProject: ...

    def call(self, action: str, *args: Any, **kwargs: Any) -> Any: ...

    def say(self, message: str) -> None: ...

    def status_message(self, now: float | None = None) -> str: ...

    def status_line(self) -> str: ...

    def frame_name(self) -> str: ...

    def world_T_cam(self) -> F64 | None: ...

    def selected_pose(self) -> F64 | None: ...

    def fields(self) -> F64 | None: ...

    def box_vertices(self, model: str, limit: int = 2000) -> F64: ...

    def select_at(self, screen_xy: tuple[float, float]) -> int: ...

    def tag_map(self) -> TagMap | None: ...

    def measured(self, instance_id: int) -> MeasuredConsistency | None: ...

    def consistency_lines(self, instance_id: int) -> tuple[str, str, bool]: ...


__all__ = ["PanelApp", "Rect"]
