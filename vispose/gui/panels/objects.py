"""Objects panel: add from the registry or a file, duplicate, delete, rename, category, display."""

from __future__ import annotations

import math

from imgui_bundle import imgui

from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember
from vispose.gui.panels.place_panel import draw_add_at_click, draw_place_section
from vispose.gui.state import RENDER_MODES


def draw_objects(app: PanelApp) -> None:
    st, sess = app.state, app.session
    if not imgui.begin("Objects")[0]:
        imgui.end()
        return
    ui = app.__dict__.setdefault("_objects_ui", {"model": 0, "file": "", "name": ""})
    names = sess.model_names()
    if names:
        imgui.set_next_item_width(160)
        _, ui["model"] = imgui.combo("##model", min(ui["model"], len(names) - 1), names)
        imgui.same_line()
        if imgui.button("Add"):
            app.call("add_object", names[ui["model"]])
        remember(app, "objects:add")
        imgui.same_line()
        draw_add_at_click(app, names[ui["model"]])
    imgui.set_next_item_width(160)
    _, ui["file"] = imgui.input_text("##file", ui["file"])
    imgui.same_line()
    if imgui.button("Add file") and ui["file"].strip():
        app.call("add_object", ui["file"].strip())
    imgui.separator()
    for inst in sess.project.sorted_instances():
        label = f"{inst.id}: {inst.name}  [{inst.model}]"
        m = app.measured(inst.id)
        offset = getattr(m.figure, "mean_offset_px", math.nan) if m is not None else math.nan
        if math.isfinite(offset):
            label += f"  {offset:.1f} px" + ("?" if m is not None and m.stale(inst.pose) else "")
        if inst.locked:
            label += "  (locked)"
        if sess.project.is_object_excluded(sess.frame_name(st.frame), inst.id):
            label += "  (excluded here)"
        if inst.body is not None:  # its pose is per frame: none where tag SLAM did not pose the body
            posed = sess.project.world_T_obj(inst.id, sess.frame_name(st.frame)) is not None
            label += f"  (on {inst.body}" + ("" if posed else ", no pose here") + ")"
        if imgui.selectable(f"{label}##obj{inst.id}", st.selected == inst.id)[0]:
            app.call("select", inst.id)
    sel = st.selected
    if sel is None or sel not in sess.project.instances:
        imgui.end()
        return
    inst = sess.project.instance(sel)
    imgui.separator()
    if ui.get("for") != sel:
        ui["name"], ui["for"] = inst.name, sel
    imgui.set_next_item_width(200)
    changed, ui["name"] = imgui.input_text("name", ui["name"], imgui.InputTextFlags_.enter_returns_true)
    if changed or (imgui.is_item_deactivated_after_edit() and ui["name"] != inst.name):
        app.call("rename", sel, ui["name"])
    if names:
        current = names.index(inst.model) if inst.model in names else -1
        imgui.set_next_item_width(200)
        changed, idx = imgui.combo("category", current, names)
        if changed and idx != current:
            app.call("set_category", sel, names[idx])
    if imgui.button("Duplicate"):
        app.call("duplicate_selected")
    remember(app, "objects:duplicate")
    imgui.same_line()
    if imgui.button("Delete"):
        app.call("delete_selected")
    remember(app, "objects:delete")
    d = st.display_of(sel)
    imgui.set_next_item_width(120)
    changed, mode_idx = imgui.combo("draw", RENDER_MODES.index(d.mode), list(RENDER_MODES))
    if changed:
        app.call("set_render_mode", sel, RENDER_MODES[mode_idx])
    imgui.set_next_item_width(120)
    changed, alpha = imgui.slider_float("alpha", d.alpha, 0.0, 1.0)
    if changed:
        app.call("set_alpha", sel, alpha)
    imgui.same_line()
    changed, _ = imgui.checkbox("visible", d.visible)
    if changed:
        app.call("toggle_visible", sel)
    draw_place_section(app, sel)
    imgui.end()
