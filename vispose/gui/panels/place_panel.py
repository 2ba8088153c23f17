"""The Objects panel's placing section: add at a click, place on a tag, place from point pairs,
refine over many frames, lock, and the selected object's consistency figure."""

from __future__ import annotations

import numpy as np
from imgui_bundle import imgui

from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember
from vispose.gui.viewport import ViewTransform


def draw_add_at_click(app: PanelApp, model: str) -> None:
    """The "Add at click" button: the next left click in the viewport drops ``model`` there."""
    st = app.state
    armed = st.add_model is not None
    if imgui.button("Cancel add" if armed else "Add at click"):
        st.add_model = None if armed else model
        if not armed:
            app.say(f"click in the viewport where {model} stands (on the nearest tag's plane)")
    remember(app, "objects:add_at_click")


def draw_place_section(app: PanelApp, sel: int) -> None:
    st = app.state
    ui = app.__dict__.setdefault("_place_ui", {"tag": 0})
    imgui.separator()
    locked = app.project.instance(sel).locked
    changed, _ = imgui.checkbox("locked", locked)
    if changed:
        app.call("toggle_lock")
    remember(app, "objects:lock")
    imgui.same_line()
    if imgui.button("Refine"):
        app.call("refine_selected")
    remember(app, "objects:refine")
    imgui.same_line()
    imgui.set_next_item_width(70)
    _, k = imgui.input_int("frames##refine_k", st.refine_frames, 1)
    st.refine_frames = int(min(max(k, 1), 32))
    draw_consistency(app, sel)
    tags = app.tag_map()
    if tags is not None and tags.world_T_tag:
        ids = sorted(tags.world_T_tag)
        imgui.set_next_item_width(90)
        _, ui["tag"] = imgui.combo("##tag", min(ui["tag"], len(ids) - 1), [f"tag {t}" for t in ids])
        imgui.same_line()
        if imgui.button("Place on tag"):
            app.call("place_on_tag", ids[ui["tag"]])
        remember(app, "objects:place_on_tag")
    place = st.place
    if place is None or place.object_id != sel:
        if imgui.button("Place from points"):
            app.call("start_click_placement")
        remember(app, "objects:place_points")
        return
    imgui.text(f"{len(place.clicks)} pairs" + (" - model point picked" if place.pending_obj is not None else ""))
    if imgui.button("Solve"):
        app.call("place_from_clicks")
    remember(app, "objects:place_solve")
    imgui.same_line()
    if imgui.button("Undo pair") and place.clicks:
        place.clicks.pop()
        place.residuals_px = None
    imgui.same_line()
    if imgui.button("Done"):
        app.call("cancel_click_placement")
    remember(app, "objects:place_done")
    if place.depth_warning:
        imgui.text_colored((1.0, 0.6, 0.2, 1.0), "warning:")
        imgui.same_line()
        imgui.text_wrapped(place.depth_warning)
    res = place.residuals_px
    for n, c in enumerate(place.clicks):
        r = "" if res is None or n >= len(res) else ("  outside" if not np.isfinite(res[n]) else f"  {res[n]:.2f} px")
        imgui.text(f"{n + 1}: {c.image} ({c.pixel_uv[0]:.1f}, {c.pixel_uv[1]:.1f}){r}")


def draw_consistency(app: PanelApp, sel: int) -> None:
    """The selection's consistency figure and label uncertainty, each with what counts as good,
    greyed and marked while stale (the object moved; measured again once it stays put)."""
    fig, unc, stale = app.consistency_lines(sel)
    if stale:
        fig += "  [stale: measuring after the edit]" if app.state.auto_measure else "  [stale: press Measure]"
    colour = (0.6, 0.6, 0.6, 1.0) if stale else (1.0, 1.0, 1.0, 1.0)
    imgui.push_style_color(imgui.Col_.text, colour)
    imgui.text_wrapped(fig)
    imgui.text_wrapped(unc)
    imgui.pop_style_color()


def draw_pairs_in_viewport(app: PanelApp, dl: imgui.ImDrawList, view: ViewTransform, ox: float, oy: float) -> None:
    """Markers of the clicked image points of the current frame, with their residuals."""
    place = app.state.place
    if place is None:
        return
    name = app.frame_name()
    col = imgui.get_color_u32((1.0, 0.5, 0.1, 1.0))
    for n, c in enumerate(place.clicks):
        if c.image != name:
            continue
        xy = view.image_to_screen(c.pixel_uv[None])[0] + (ox, oy)
        dl.add_circle((float(xy[0]), float(xy[1])), 6.0, col, 0, 2.0)
        label = str(n + 1)
        if place.residuals_px is not None and n < len(place.residuals_px):
            label += f" {place.residuals_px[n]:.1f}px"
        dl.add_text((float(xy[0]) + 7, float(xy[1]) - 7), col, label)


__all__ = ["draw_add_at_click", "draw_consistency", "draw_pairs_in_viewport", "draw_place_section"]
