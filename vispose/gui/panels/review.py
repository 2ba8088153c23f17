"""Review panel: exclusions, tag-SLAM quality of the frame, suggested outliers, display toggles,
display-only enhancement, and the export button (the same export as ``vispose export``)."""

from __future__ import annotations

from imgui_bundle import imgui

from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember
from vispose.gui.state import ENHANCE_MODES


def draw_review(app: PanelApp) -> None:
    st, sess = app.state, app.session
    if not imgui.begin("Review")[0]:
        imgui.end()
        return
    # the export row first, so the button stays put whatever the rest of the panel shows
    imgui.set_next_item_width(-90)
    _, app.export_path = imgui.input_text("##export", app.export_path)
    imgui.same_line()
    if imgui.button("Export"):
        app.call("export", app.export_path, wait=False)
    remember(app, "review:export")
    imgui.separator()
    name = sess.frame_name(st.frame)
    excluded = sess.project.is_frame_excluded(name)
    if imgui.checkbox(f"exclude frame {name} (X)", excluded)[0]:
        app.call("toggle_frame_excluded")
    if st.selected is not None and st.selected in sess.project.instances:
        obj_ex = sess.project.is_object_excluded(name, st.selected)
        if imgui.checkbox("exclude the selected object in this frame (C)", obj_ex)[0]:
            app.call("toggle_object_excluded")
    rms = sess.rms_px(st.frame)
    flag = sess.quality_flag(st.frame)
    imgui.text(f"tag SLAM: rms {'-' if rms is None else f'{rms:.2f} px'}  {flag}")
    outliers = [i for i, f in enumerate(sess.outlier_flags()) if f]
    imgui.text(f"suggested outliers: {len(outliers)}")
    imgui.same_line()
    if imgui.button("prev ([)"):
        app.call("jump_outlier", -1)
    imgui.same_line()
    if imgui.button("next (])"):
        app.call("jump_outlier", 1)
    if outliers and imgui.begin_child("##outliers", (0, 80)):
        for i in outliers[:500]:
            r = sess.rms_px(i)
            label = f"{sess.frame_name(i)}  {'-' if r is None else f'{r:.2f} px'} {sess.quality_flag(i)}"
            if imgui.selectable(f"{label}##out{i}", i == st.frame)[0]:
                app.call("goto", i)
        imgui.end_child()
    imgui.separator()
    v = st.view
    if imgui.checkbox("models (H)", v.show_models)[0]:
        app.call("toggle_models")
    imgui.same_line()
    if imgui.checkbox("boxes (B)", v.show_boxes)[0]:
        app.call("toggle_boxes")
    imgui.same_line()
    if imgui.checkbox("tags (Shift+T)", v.show_tags)[0]:
        app.call("toggle_tags")
    imgui.same_line()
    if imgui.checkbox("follow when zoomed", v.follow)[0]:
        app.call("toggle_follow")
    e = v.enhancement
    imgui.set_next_item_width(110)
    changed, idx = imgui.combo("enhance (T)", ENHANCE_MODES.index(e.mode), list(ENHANCE_MODES))
    if changed:
        e.mode = ENHANCE_MODES[idx]
    imgui.same_line()
    imgui.set_next_item_width(110)
    _, e.gamma = imgui.slider_float("gamma", e.gamma, 0.3, 3.0, "%.2f")
    imgui.text_disabled("enhancement is display only: exports never see it")
    imgui.end()
