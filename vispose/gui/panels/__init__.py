"""The annotator's panels: one function per panel, each a function of the app's state.

:func:`draw_all` lays out the dock space (first frame: the default layout), the menu bar, the
status bar, every open panel and the modal prompts. Panels read ``app.state``,
``app.session`` and ``app.scene`` and act only through ``app``'s action methods.
"""

from __future__ import annotations

from imgui_bundle import imgui

from vispose.gui.focus_view import draw_focus_panel
from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.contact_sheet import draw_contact_sheet
from vispose.gui.panels.depth_strip import draw_depth_strip
from vispose.gui.panels.help import draw_help
from vispose.gui.panels.menu import draw_menu, draw_prompts, draw_status_bar
from vispose.gui.panels.objects import draw_objects
from vispose.gui.panels.pose import draw_pose
from vispose.gui.panels.review import draw_review
from vispose.gui.panels.timeline_panel import draw_timeline
from vispose.gui.panels.viewport_panel import draw_viewport

STATUS_HEIGHT = 26.0
DOCK_NAME = "MainDock"

#: (state name, window title, draw function) of every panel but the viewport
PANELS = (
    ("focus", "Focus view", draw_focus_panel),
    ("objects", "Objects", draw_objects),
    ("pose", "Pose", draw_pose),
    ("contact", "Contact sheet", draw_contact_sheet),
    ("depth", "Depth check", draw_depth_strip),
    ("timeline", "Timeline", draw_timeline),
    ("review", "Review", draw_review),
    ("help", "Help", draw_help),
)


def _background_from_screen(title: str) -> None:
    """A panel docked in the main dock space draws no background of its own: the window is
    cleared to the panels' background colour (:func:`screen_color`) before imgui draws, and
    the dock space tiles it, so the picture is the same with one full-window fill less (a
    blended fill per pixel, the largest part of a frame on a software rasterizer). Floating
    panels keep theirs. Decided from the last frame's docking, before the panel begins."""
    win = imgui.internal.find_window_by_name(title)
    node = None if win is None else win.dock_node
    if node is not None and imgui.internal.dock_node_get_root_node(node).is_dock_space():
        imgui.set_next_window_bg_alpha(0.0)


def screen_color(base: tuple[float, float, float]) -> tuple[float, float, float]:
    """The colour of a docked panel's background over ``base``: what the window is cleared to."""
    c = imgui.get_style().color_(imgui.Col_.window_bg)
    a = float(c.w)
    return (c.x * a + base[0] * (1 - a), c.y * a + base[1] * (1 - a), c.z * a + base[2] * (1 - a))


def _split(node: int, direction: imgui.Dir, ratio: float) -> tuple[int, int]:
    """(node at ``direction``, the rest) of a dock split (the binding returns (ret, at_dir, opposite))."""
    out = imgui.internal.dock_builder_split_node_py(node, direction, ratio)
    return out[-2], out[-1]


def _default_layout(dock_id: int, size: tuple[float, float]) -> None:
    """Viewport in the middle; focus view, objects and pose on the right; timeline, contact
    sheet and review below."""
    internal = imgui.internal
    internal.dock_builder_remove_node(dock_id)
    internal.dock_builder_add_node(dock_id, imgui.internal.DockNodeFlagsPrivate_.dock_space)
    internal.dock_builder_set_node_size(dock_id, size)
    right, main = _split(dock_id, imgui.Dir.right, 0.30)
    bottom, main = _split(main, imgui.Dir.down, 0.26)
    right_top, right_bottom = _split(right, imgui.Dir.up, 0.45)
    internal.dock_builder_dock_window("Viewport", main)
    internal.dock_builder_dock_window("Focus view", right_top)
    internal.dock_builder_dock_window("Objects", right_bottom)
    internal.dock_builder_dock_window("Pose", right_bottom)
    internal.dock_builder_dock_window("Help", right_bottom)
    internal.dock_builder_dock_window("Timeline", bottom)
    internal.dock_builder_dock_window("Contact sheet", bottom)
    internal.dock_builder_dock_window("Depth check", bottom)
    internal.dock_builder_dock_window("Review", bottom)
    internal.dock_builder_finish(dock_id)


def draw_all(app: PanelApp) -> None:
    """Everything of one frame (see the module docstring)."""
    vp = imgui.get_main_viewport()
    menu_h = draw_menu(app)
    host_pos = (vp.pos.x, vp.pos.y + menu_h)
    host_size = (vp.size.x, max(vp.size.y - menu_h - STATUS_HEIGHT, 50.0))
    imgui.set_next_window_pos(host_pos)
    imgui.set_next_window_size(host_size)
    flags = (
        imgui.WindowFlags_.no_title_bar
        | imgui.WindowFlags_.no_resize
        | imgui.WindowFlags_.no_move
        | imgui.WindowFlags_.no_collapse
        | imgui.WindowFlags_.no_docking
        | imgui.WindowFlags_.no_bring_to_front_on_focus
        | imgui.WindowFlags_.no_nav_focus
        | imgui.WindowFlags_.no_background
    )
    imgui.push_style_var(imgui.StyleVar_.window_padding, (0.0, 0.0))
    imgui.push_style_var(imgui.StyleVar_.window_border_size, 0.0)
    imgui.begin("##dockhost", None, flags)
    imgui.pop_style_var(2)
    dock_id = imgui.get_id(DOCK_NAME)
    if not app._layout_done:
        if app.ini_path is None or imgui.internal.dock_builder_get_node(dock_id) is None:
            _default_layout(dock_id, host_size)
        app._layout_done = True
    imgui.dock_space(dock_id, (0.0, 0.0))
    imgui.end()
    app.widgets.clear()
    _background_from_screen("Viewport")
    draw_viewport(app)
    # one panel brought to the front per frame, once the default layout has docked every window
    pending = app.state.raise_panels
    raising = pending[0] if pending and app.frames_drawn >= 2 else None
    # Tab never walks the keyboard focus into a widget (it is the edit-frame key, and a field it
    # focused would swallow the nudge keys); text fields are still edited by clicking them
    imgui.push_item_flag(imgui.ItemFlags_.no_tab_stop, True)
    for name, title, fn in PANELS:
        if app.state.panels.get(name, False):
            if name == raising:
                imgui.set_next_window_focus()
            _background_from_screen(title)
            fn(app)
    imgui.pop_item_flag()
    if raising is not None:
        pending.pop(0)
    draw_status_bar(app, (vp.pos.x, vp.pos.y + vp.size.y - STATUS_HEIGHT), (vp.size.x, STATUS_HEIGHT))
    draw_prompts(app)


__all__ = ["PANELS", "draw_all", "screen_color"]
