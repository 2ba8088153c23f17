"""Help panel: every key binding (from :mod:`vispose.gui.shortcuts`) and mouse control."""

from __future__ import annotations

from typing import Any

from imgui_bundle import imgui

from vispose.gui.shortcuts import MOUSE_HELP, SHORTCUTS


def draw_help(app: Any) -> None:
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
            if imgui.begin_table(f"##keys_{group}", 2, imgui.TableFlags_.row_bg):
                for sc in items:
                    imgui.table_next_row()
                    imgui.table_next_column()
                    imgui.text(sc.label())
                    imgui.table_next_column()
                    imgui.text(sc.help)
                imgui.end_table()
    if imgui.collapsing_header("mouse", imgui.TreeNodeFlags_.default_open):
        if imgui.begin_table("##mouse", 2, imgui.TableFlags_.row_bg):
            for what, does in MOUSE_HELP:
                imgui.table_next_row()
                imgui.table_next_column()
                imgui.text(what)
                imgui.table_next_column()
                imgui.text(does)
            imgui.end_table()
    imgui.end()
