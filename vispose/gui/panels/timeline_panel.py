"""Timeline: slider, step, play/pause at a rate, next flagged frame, and a per-frame quality strip
(tag-SLAM RMS colour, excluded frames grey, pose-less frames black, the playhead white)."""

from __future__ import annotations

import math

import numpy as np
from imgui_bundle import imgui

from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember

STRIP_HEIGHT = 22.0


def _u32(r: float, g: float, b: float, a: float = 1.0) -> int:
    return imgui.color_convert_float4_to_u32(imgui.ImVec4(r, g, b, a))


def frame_colors(app: PanelApp) -> list[tuple[float, float, float]]:
    """RGB of every frame on the strip."""
    sess = app.session
    excluded = sess.excluded_flags()
    out = []
    for i in range(sess.n_frames):
        if sess.world_T_cam(i) is None:
            out.append((0.0, 0.0, 0.0))
        elif excluded[i]:
            out.append((0.45, 0.45, 0.45))
        else:
            rms = sess.rms_px(i)
            flagged = sess.is_flagged(i)
            if rms is None:
                out.append((0.85, 0.55, 0.1) if flagged else (0.2, 0.5, 0.8))
            else:  # green (0 px) -> yellow (1 px) -> red (>= 2 px)
                t = float(np.clip(rms / 2.0, 0.0, 1.0))
                out.append((min(1.0, 2 * t), min(1.0, 2 * (1 - t)), 0.1))
    return out


def _widest_name(app: PanelApp) -> float:
    """Pixel width of the longest frame name (measured once per session)."""
    sess = app.session
    cache = app.__dict__.setdefault("_timeline_name_w", {})
    if id(sess) not in cache:
        names = [sess.frame_name(i) for i in range(sess.n_frames)]
        longest = max(names, key=len, default="")
        cache.clear()
        cache[id(sess)] = float(imgui.calc_text_size(longest + "  ").x)
    return float(cache[id(sess)])


def draw_timeline(app: PanelApp) -> None:
    st, sess = app.state, app.session
    if not imgui.begin("Timeline")[0]:
        imgui.end()
        return
    n = sess.n_frames
    if imgui.button("|<"):
        app.call("goto", 0)
    imgui.same_line()
    if imgui.button("<"):
        app.call("step", -1)
    imgui.same_line()
    if imgui.button("Pause" if st.playback.playing else "Play"):
        app.call("toggle_play")
    remember(app, "timeline:play")
    imgui.same_line()
    if imgui.button(">"):
        app.call("step", 1)
    remember(app, "timeline:next")
    imgui.same_line()
    if imgui.button(">|"):
        app.call("goto", n - 1)
    imgui.same_line()
    imgui.set_next_item_width(80)
    changed, fps = imgui.input_float("fps", st.playback.fps, 0.0, 0.0, "%.1f")
    if changed and 0.1 <= fps <= 120:
        st.playback.fps = fps
        app.clock.fps = fps
    imgui.same_line()
    _, st.playback.loop = imgui.checkbox("loop", st.playback.loop)
    imgui.same_line()
    if imgui.button("next flagged"):
        app.call("jump_flagged", 1)
    # the slider's own label is the live value; the file name beside it is the name of that same
    # value (a name baked into the format was the previous frame's while dragging)
    name_w = _widest_name(app) + imgui.get_style().item_spacing.x
    imgui.set_next_item_width(max(80.0, imgui.get_content_region_avail().x - name_w))
    changed, idx = imgui.slider_int("##frame", st.frame, 0, max(n - 1, 0), f"frame %d / {n - 1}")
    if changed:
        app.call("goto", idx)
    imgui.same_line()
    imgui.text(sess.frame_name(idx))
    remember(app, "timeline:name")
    _draw_strip(app)
    imgui.end()


def _draw_strip(app: PanelApp) -> None:
    st, sess = app.state, app.session
    n = sess.n_frames
    pos = imgui.get_cursor_screen_pos()
    width = max(float(imgui.get_content_region_avail().x), 10.0)
    imgui.invisible_button("##strip", (width, STRIP_HEIGHT))
    dl = imgui.get_window_draw_list()
    colors = frame_colors(app)
    bins = int(min(n, width))
    per_bin = n / bins
    for b in range(bins):
        lo, hi = int(math.floor(b * per_bin)), max(int(math.floor((b + 1) * per_bin)), int(math.floor(b * per_bin)) + 1)
        # the worst frame of the bin shows (black < grey < red < ... < green)
        c = min(colors[lo:hi], key=lambda rgb: (rgb != (0.0, 0.0, 0.0), rgb[1] - rgb[0]))
        x0 = pos.x + b * width / bins
        x1 = pos.x + (b + 1) * width / bins
        dl.add_rect_filled((x0, pos.y), (x1, pos.y + STRIP_HEIGHT), _u32(*c))
    x = pos.x + (st.frame + 0.5) * width / n
    dl.add_line((x, pos.y - 2), (x, pos.y + STRIP_HEIGHT + 2), _u32(1, 1, 1), 2.0)
    for p in st.contact.pinned:
        xp = pos.x + (p + 0.5) * width / n
        dl.add_triangle_filled((xp - 4, pos.y), (xp + 4, pos.y), (xp, pos.y + 6), _u32(0.3, 0.8, 1.0))
    if imgui.is_item_hovered():
        mx = imgui.get_io().mouse_pos.x
        i = int(np.clip((mx - pos.x) / width * n, 0, n - 1))
        rms = sess.rms_px(i)
        rms_text = "-" if rms is None else f"{rms:.2f} px"
        imgui.set_tooltip(f"{sess.frame_name(i)}  rms {rms_text}  {sess.quality_flag(i)}")
        if imgui.is_mouse_down(imgui.MouseButton_.left):
            app.call("goto", i)
