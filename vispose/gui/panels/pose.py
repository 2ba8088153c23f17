"""Pose panel: edit frame, coarse/fine steps, nudge buttons, typed x y z roll pitch yaw."""

from __future__ import annotations

import math
from typing import get_args

from imgui_bundle import imgui

from vispose.gui.editing import EDIT_FRAMES, FieldFrame
from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember

FIELD_LABELS = ("x (m)", "y (m)", "z (m)", "roll (deg)", "pitch (deg)", "yaw (deg)")


def draw_pose(app: PanelApp) -> None:
    e = app.state.edit
    if not imgui.begin("Pose")[0]:
        imgui.end()
        return
    imgui.text("edit frame:")
    for f in EDIT_FRAMES:
        imgui.same_line()
        if imgui.radio_button(f, e.frame == f):
            app.call("set_edit_frame", f)
        remember(app, f"pose:frame:{f}")
    _, e.fine = imgui.checkbox("fine steps (G)", e.fine)
    imgui.set_next_item_width(110)
    changed, mm = imgui.input_float("coarse mm", e.coarse_translation * 1000, 0.0, 0.0, "%.2f")
    if changed and mm > 0:
        e.coarse_translation = mm / 1000
    imgui.same_line()
    imgui.set_next_item_width(110)
    changed, mm = imgui.input_float("fine mm", e.fine_translation * 1000, 0.0, 0.0, "%.2f")
    if changed and mm > 0:
        e.fine_translation = mm / 1000
    imgui.set_next_item_width(110)
    changed, deg = imgui.input_float("coarse deg", math.degrees(e.coarse_rotation), 0.0, 0.0, "%.2f")
    if changed and deg > 0:
        e.coarse_rotation = math.radians(deg)
    imgui.same_line()
    imgui.set_next_item_width(110)
    changed, deg = imgui.input_float("fine deg", math.degrees(e.fine_rotation), 0.0, 0.0, "%.2f")
    if changed and deg > 0:
        e.fine_rotation = math.radians(deg)
    imgui.separator()
    for label, action in (("move", "nudge_translate"), ("turn", "nudge_rotate")):
        imgui.text(f"{label}:")
        for axis, name in enumerate("xyz"):
            for sign in (-1, 1):
                imgui.same_line()
                text = f"{'+' if sign > 0 else '-'}{name}"
                if imgui.button(f"{text}##{action}"):
                    app.call(action, axis, sign)
                remember(app, f"pose:{label}{text}")
    imgui.separator()
    imgui.text("fields in")
    for ff in get_args(FieldFrame):
        imgui.same_line()
        if imgui.radio_button(f"{ff}##fields", e.field_frame == ff):
            e.field_frame = ff
    values = app.fields()
    if values is None:
        imgui.text_disabled("select an object (camera fields need a posed frame)")
        imgui.end()
        return
    for i, label in enumerate(FIELD_LABELS):
        imgui.set_next_item_width(140)
        fmt = "%.4f" if i < 3 else "%.2f"
        changed, v = imgui.input_float(label, float(values[i]), 0.0, 0.0, fmt, imgui.InputTextFlags_.enter_returns_true)
        if changed:
            new = values.copy()
            new[i] = v
            app.call("set_fields", new)
    imgui.end()
