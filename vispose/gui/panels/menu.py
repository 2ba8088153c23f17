"""Menu bar, status bar and the modal prompts (crash recovery, unsaved changes on quit)."""

from __future__ import annotations

from imgui_bundle import imgui

from vispose.gui.panel_app import PanelApp


def remember(app: PanelApp, name: str) -> None:
    """Record the screen rectangle of the last widget under ``name`` (``app.widgets``)."""
    a, b = imgui.get_item_rect_min(), imgui.get_item_rect_max()
    app.widgets[name] = (float(a.x), float(a.y), float(b.x), float(b.y))


PANEL_TITLES = {
    "focus": "Focus view",
    "objects": "Objects",
    "pose": "Pose",
    "contact": "Contact sheet",
    "depth": "Depth check",
    "timeline": "Timeline",
    "review": "Review",
    "help": "Help",
}


def draw_menu(app: PanelApp) -> float:
    """The main menu bar; returns its height."""
    height = 0.0
    app.menu_was_open, app.menu_open = app.menu_open, False
    if imgui.begin_main_menu_bar():
        height = imgui.get_window_size().y
        app.menu_open = imgui.is_popup_open("", imgui.PopupFlags_.any_popup_id)
        if imgui.begin_menu("File"):
            if imgui.menu_item("Save", "Ctrl+S", False)[0]:
                app.call("save")
            if imgui.menu_item("Export COCO...", "", False)[0]:
                app.state.panels["review"] = True
                app.say("set the export path in the Review panel and press Export")
            imgui.separator()
            if imgui.menu_item("Quit", "Ctrl+Q", False)[0]:
                app.call("request_quit")
            imgui.end_menu()
        if imgui.begin_menu("Edit"):
            stack = app.session.stack
            if imgui.menu_item(f"Undo {stack.undo_label() or ''}", "Ctrl+Z", False, stack.can_undo)[0]:
                app.call("undo")
            if imgui.menu_item(f"Redo {stack.redo_label() or ''}", "Ctrl+Shift+Z", False, stack.can_redo)[0]:
                app.call("redo")
            imgui.end_menu()
        if imgui.begin_menu("View"):
            for key, title in PANEL_TITLES.items():
                clicked, on = imgui.menu_item(title, "", app.state.panels.get(key, False))
                if clicked:
                    app.state.panels[key] = on
            imgui.separator()
            v = app.state.view
            if imgui.menu_item("Models", "H", v.show_models)[0]:
                app.call("toggle_models")
            if imgui.menu_item("Boxes", "B", v.show_boxes)[0]:
                app.call("toggle_boxes")
            if imgui.menu_item("Tag overlay", "Shift+T", v.show_tags)[0]:
                app.call("toggle_tags")
            if imgui.menu_item("Follow selection when zoomed", "", v.follow)[0]:
                app.call("toggle_follow")
            if imgui.menu_item("Fit image", "Home", False)[0]:
                app.call("fit_view")
            imgui.end_menu()
        if imgui.begin_menu("Help"):
            if imgui.menu_item("Controls", "F1", app.state.panels.get("help", False))[0]:
                app.call("toggle_help")
            imgui.end_menu()
        imgui.end_main_menu_bar()
    return float(height)


def draw_status_bar(app: PanelApp, pos: tuple[float, float], size: tuple[float, float]) -> None:
    """Active frame, object, step size and edit frame; the last message on the right."""
    imgui.set_next_window_pos(pos)
    imgui.set_next_window_size(size)
    flags = (
        imgui.WindowFlags_.no_title_bar
        | imgui.WindowFlags_.no_resize
        | imgui.WindowFlags_.no_move
        | imgui.WindowFlags_.no_docking
        | imgui.WindowFlags_.no_scrollbar
        | imgui.WindowFlags_.no_saved_settings
        | imgui.WindowFlags_.no_focus_on_appearing
        | imgui.WindowFlags_.no_nav_focus
    )
    imgui.push_style_var(imgui.StyleVar_.window_padding, (8.0, 4.0))
    imgui.begin("##status", None, flags)
    imgui.pop_style_var()
    imgui.text(app.status_line())
    msg = app.session.autosaver.last_error or app.status_message()
    if msg:
        imgui.same_line()
        imgui.text_disabled(f"  {msg}")
    imgui.end()


#: Prompts that ask for an answer: the app method taking it, and its buttons (label, answer,
#: the name the GUI tests find the button by, or None).
_PROMPT_ANSWERS: dict[str, tuple[str, tuple[tuple[str, str, str | None], ...]]] = {
    "recover": (
        "answer_recovery",
        (("Restore autosaved work", "recover", "prompt:recover"), ("Discard it", "discard", None)),
    ),
    "quit": (
        "answer_quit",
        (
            ("Save and quit", "save", "prompt:save"),
            ("Quit without saving", "discard", "prompt:discard"),
            ("Cancel", "cancel", "prompt:cancel"),
        ),
    ),
}


def draw_prompts(app: PanelApp) -> None:
    """Modal questions: restore autosaved work after a crash; unsaved changes on quit; notices."""
    prompt = app.state.prompt
    if prompt is None:
        return
    title = {"recover": "Recover unsaved work", "quit": "Unsaved changes", "error": "Error", "info": "Notice"}[
        prompt.kind
    ]
    if not imgui.is_popup_open(title):
        imgui.open_popup(title)
    vp = imgui.get_main_viewport()
    imgui.set_next_window_pos((vp.pos.x + vp.size.x / 2, vp.pos.y + vp.size.y / 2), imgui.Cond_.always, (0.5, 0.5))
    opened, _ = imgui.begin_popup_modal(title, None, imgui.WindowFlags_.always_auto_resize)
    if not opened:
        return
    imgui.text_wrapped(prompt.message)
    imgui.spacing()
    answers = _PROMPT_ANSWERS.get(prompt.kind)
    if answers is not None:
        action, buttons = answers
        for i, (label, answer, key) in enumerate(buttons):
            if i:
                imgui.same_line()
            if imgui.button(label):
                app.call(action, answer)
                imgui.close_current_popup()
            if key is not None:
                remember(app, key)
    elif imgui.button("OK"):
        app.state.prompt = None
        imgui.close_current_popup()
    imgui.end_popup()
