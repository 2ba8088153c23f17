"""Help panel: every key binding (from :mod:`vispose.gui.shortcuts`) and mouse control."""

from __future__ import annotations

from typing import Any

from imgui_bundle import imgui

from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember
from vispose.gui.shortcuts import MOUSE_HELP, SHORTCUTS


def _begin_table(name: str) -> bool:
    """A two-column table: the key as wide as its text, the description taking the rest of the
    panel and wrapping there (a narrow panel cut the descriptions off)."""
    if not imgui.begin_table(name, 2, imgui.TableFlags_.row_bg | imgui.TableFlags_.sizing_fixed_fit):
        return False
    imgui.table_setup_column("key", imgui.TableColumnFlags_.width_fixed)
    imgui.table_setup_column("does", imgui.TableColumnFlags_.width_stretch)
    return True


def _row(app: PanelApp, key: str, does: str) -> None:
    imgui.table_next_row()
    imgui.table_next_column()
    imgui.text(key)
    imgui.table_next_column()
    imgui.text_wrapped(does)
    remember(app, f"help:{key}")  # tests check the wrapped text stays inside the panel


def draw_help(app: PanelApp) -> None:
    opened, keep = imgui.begin("Help", True)
    if keep is False:
        app.state.panels["help"] = False
    if not opened:
        imgui.end()
        return
    imgui.text_wrapped(
        "Poses are stored in the world frame: an alignment made on one frame holds on every frame. "
        "Nudges move in the edit frame (camera, object or world; Tab cycles)."
    )
    groups: dict[str, list[Any]] = {}
    for sc in SHORTCUTS:
        groups.setdefault(sc.group, []).append(sc)
    for group, items in groups.items():
        if imgui.collapsing_header(group, imgui.TreeNodeFlags_.default_open):
            if _begin_table(f"##keys_{group}"):
                for sc in items:
                    _row(app, sc.label(), sc.help)
                imgui.end_table()
    if imgui.collapsing_header("mouse", imgui.TreeNodeFlags_.default_open):
        if _begin_table("##mouse"):
            for what, does in MOUSE_HELP:
                _row(app, what, does)
            imgui.end_table()
    imgui.end()
