"""Contact sheet: N frames spread over the sequence (or pinned), all with the current poses, so an
alignment is judged across viewpoints. Thumbnails re-render lazily, a couple per GUI frame, so
editing stays responsive."""

from __future__ import annotations

import functools

from imgui_bundle import imgui

from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember
from vispose.gui.timeline import contact_sheet_frames, thumbnail_layout
from vispose.gui.viewport import shrink

RENDERS_PER_FRAME = 2


def sheet_frames(app: PanelApp) -> list[int]:
    c = app.state.contact
    return contact_sheet_frames(app.session.posed_frames(), c.count, c.pinned, c.auto)


@functools.lru_cache(maxsize=256)
def _fit(text: str, width: float) -> str:
    """``text``, shortened with an ellipsis to at most ``width`` pixels (a caption never widens
    its thumbnail's column); remembered, as the same captions are drawn every frame."""
    if imgui.calc_text_size(text).x <= width:
        return text
    while len(text) > 1 and imgui.calc_text_size(text + "...").x > width:
        text = text[:-1]
    return text + "..."


def draw_contact_sheet(app: PanelApp) -> None:
    st, sess, scene = app.state, app.session, app.scene
    if not imgui.begin("Contact sheet")[0]:
        imgui.end()
        return
    c = st.contact
    imgui.set_next_item_width(100)
    changed, n = imgui.slider_int("frames", c.count, 1, 16)
    if changed:
        c.count = n
    imgui.same_line()
    _, c.auto = imgui.checkbox("spread automatically", c.auto)
    imgui.same_line()
    if imgui.button("pin this frame (P)"):
        app.call("toggle_pin")
    frames = sheet_frames(app)
    scene.drop_thumbs(set(frames))
    cam = sess.camera
    style = imgui.get_style()
    avail = imgui.get_content_region_avail().x
    cols, tw = thumbnail_layout(
        avail, len(frames), c.thumb_width, spacing=style.item_spacing.x, padding=style.frame_padding.x
    )
    th = int(round(tw * cam.height / cam.width))
    tcam = cam.resized(tw, th)
    scale = tw / cam.width
    budget = 0 if scene.busy else RENDERS_PER_FRAME
    state_key = (id(sess.project), sess.stack.state, st.display_key(), st.view.enhancement.key(), tw)
    for k, i in enumerate(frames):
        layer = scene.thumb(i)
        img = sess.prefetcher.request(i, scale, low=True)
        T_cam = sess.world_T_cam(i)
        key = (i, state_key)
        if img is not None and T_cam is not None and layer.key != key and budget > 0:
            small = shrink(img, (tw, th)) if img.shape[1] != tw else img
            disp = scene.enhanced(("thumb", i, small.shape), small, st)
            objs = scene.render_objects(st, sess.frame_name(i))
            scene.draw_small(layer, tcam, T_cam, objs, disp, key)
            budget -= 1
        if k % cols:
            imgui.same_line()
        imgui.begin_group()
        if layer.texture is not None:
            if imgui.image_button(f"##thumb{i}", imgui.ImTextureRef(layer.glo), (tw, th), (0, 1), (1, 0)):
                app.call("goto", i)
            remember(app, f"contact:{i}")
            if imgui.is_item_clicked(imgui.MouseButton_.right):
                app.call("toggle_pin", i)
        else:
            imgui.button(f"loading##thumb{i}", (tw, th))
        pin = " (pinned)" if i in c.pinned else ""
        cur = "> " if i == st.frame else ""
        imgui.text(_fit(f"{cur}{i}: {sess.frame_name(i)}{pin}", tw + 2 * style.frame_padding.x))
        imgui.end_group()
    imgui.end()
