"""The main viewport: the raw fisheye frame, the models drawn through the lens, mouse editing."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from imgui_bundle import imgui

from vispose.gui.crop_plan import display_scale, plan_crop
from vispose.gui.editing import DRAG_RADIANS_PER_PX, swept_angle
from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.place_panel import draw_pairs_in_viewport
from vispose.gui.state import DragState, object_color
from vispose.gui.viewport import ViewTransform, fit_zoom, pan_by, place_labels, zoom_about
from vispose.typing import F64

if TYPE_CHECKING:
    from vispose.gui.scene import Scene

WHEEL_ZOOM = 1.15


def _col(bgr: tuple[float, float, float], a: float = 1.0) -> int:
    b, g, r = bgr
    return imgui.color_convert_float4_to_u32(imgui.ImVec4(r, g, b, a))


def frame_scale(app: PanelApp) -> float:
    """Resolution the viewport decodes the current frame at: what the zoom needs
    (:func:`display_scale`), and at most half resolution while playing."""
    s = display_scale(app.state.view.zoom)
    return min(s, 0.5) if app.state.playback.playing else s


def _prefetch(app: PanelApp, scale: float) -> None:
    st, sess = app.state, app.session
    n = sess.n_frames
    if st.playback.playing:
        ahead = max(2, int(st.playback.fps))
        sess.prefetcher.prefetch([(st.frame + k) % n for k in range(1, ahead + 1)], scale)
    else:  # neighbours at full resolution, and at the viewport's (resized from it, not decoded)
        near = [i for i in (st.frame + 1, st.frame - 1, st.frame + 2) if 0 <= i < n]
        sess.prefetcher.prefetch(near, (1.0, scale) if scale < 1.0 else 1.0)


def draw_viewport(app: PanelApp) -> None:
    st, sess, scene = app.state, app.session, app.scene
    imgui.push_style_var(imgui.StyleVar_.window_padding, (0.0, 0.0))
    flags = imgui.WindowFlags_.no_scrollbar | imgui.WindowFlags_.no_scroll_with_mouse
    imgui.begin("Viewport", None, flags)
    imgui.pop_style_var()
    pos = imgui.get_cursor_screen_pos()
    avail = imgui.get_content_region_avail()
    w, h = max(float(avail.x), 16.0), max(float(avail.y), 16.0)
    cam = sess.camera
    size = (cam.width, cam.height)
    if st.view.fit:
        st.view.zoom, st.view.center_uv = fit_zoom(size, (w, h))
    view = ViewTransform(size, (w, h), st.view.zoom, st.view.center_uv)
    app.view, app.viewport_origin = view, (float(pos.x), float(pos.y))

    scale = frame_scale(app)
    image = sess.prefetcher.request(st.frame, scale)
    if image is not None and scale < 1.0:  # the full frame reduced once, not by each use
        reduced = sess.prefetcher.scaled(st.frame, scale)
        image = image if reduced is None else reduced
    if not st.playback.playing:
        sess.prefetcher.request(st.frame, 1.0)  # full resolution when paused (served first)
    _prefetch(app, scale)
    T_cam = sess.world_T_cam(st.frame)
    enh_key = st.view.enhancement.key()
    disp = None
    if image is not None:
        frame_key = (st.frame, image.shape, enh_key)
        disp = scene.enhanced(frame_key, image, st)
        if T_cam is not None:
            objs = scene.render_objects(st, sess.frame_name(st.frame))
            state_key = (id(sess.project), sess.stack.state, st.display_key())
            scene.update_composite(view, T_cam, objs, frame_key, disp, state_key, moving=st.selected)
    dl = imgui.get_window_draw_list()
    dl.push_clip_rect((pos.x, pos.y), (pos.x + w, pos.y + h), True)
    ox, oy = float(pos.x), float(pos.y)
    comp_key = scene.composite.key
    comp_ok = (
        T_cam is not None
        and isinstance(comp_key, tuple)  # (crop plan, (frame, ...), ...)
        and comp_key[1][0] == st.frame
        and scene.frame_layer.texture is not None
    )
    covered = comp_ok and isinstance(comp_key, tuple) and comp_key[0] == plan_crop(view, cam)  # shows all of it
    if not covered and disp is not None:  # uploaded only when shown (no pose, or no composite yet)
        width = int(max(64, round(cam.width * display_scale(st.view.zoom))))
        scene.update_underlay((st.frame, disp.shape, enh_key), disp, max_width=width)
    if (
        not covered
        and scene.underlay.texture is not None
        and isinstance(scene.underlay.key, tuple)  # ((frame, ...), ...)
        and (scene.underlay.key[0][0] == st.frame or image is None)  # the last frame until this one decodes
    ):
        x0, y0, x1, y1 = view.image_rect_on_screen()
        dl.add_image(imgui.ImTextureRef(scene.underlay.glo), (ox + x0, oy + y0), (ox + x1, oy + y1))
    if comp_ok:
        _draw_composite(scene, dl, view, ox, oy)
    if image is None:
        err = sess.prefetcher.error(st.frame)
        dl.add_text((ox + 10, oy + 30), _col((0.3, 0.3, 1.0)), err or f"decoding frame {st.frame} ...")
    if T_cam is None:
        dl.add_text((ox + 10, oy + 10), _col((0.2, 0.4, 1.0)), f"frame {sess.frame_name(st.frame)} has no camera pose")
    if sess.project.is_frame_excluded(sess.frame_name(st.frame)):
        reason = sess.project.frame_exclusion(sess.frame_name(st.frame))
        dl.add_text((ox + 10, oy + h - 24), _col((0.2, 0.6, 1.0)), f"EXCLUDED ({reason})")
    if st.view.show_boxes and T_cam is not None:
        _draw_boxes(app, dl, view, T_cam, ox, oy)
    if st.view.show_tags and sess.tags is not None:
        _draw_tags(app, dl, view, T_cam, ox, oy)
    draw_pairs_in_viewport(app, dl, view, ox, oy)
    _mark_selection(app, dl, view, T_cam, ox, oy)
    dl.pop_clip_rect()
    _interact(app, view, pos, w, h)
    imgui.end()


def _draw_composite(scene: Scene, dl: imgui.ImDrawList, view: ViewTransform, ox: float, oy: float) -> None:
    """The composite's frame over its image rectangle, then the composite texture over the
    objects' region of it (rendered with image row 0 at the framebuffer's top: v flipped)."""
    frame, comp = scene.frame_layer, scene.composite
    u0, v0, u1, v1 = comp.rect
    a = view.image_to_screen([[u0, v0], [u1, v1]])
    dl.add_image(imgui.ImTextureRef(frame.glo), (ox + a[0, 0], oy + a[0, 1]), (ox + a[1, 0], oy + a[1, 1]))
    region = scene.composite_region
    if region is None or comp.texture is None:
        return
    w, h = comp.texture.size
    x0, y0, x1, y1 = region
    sx, sy = (u1 - u0) / w, (v1 - v0) / h  # image pixels per composite pixel
    b = view.image_to_screen([[u0 + x0 * sx, v0 + y0 * sy], [u0 + x1 * sx, v0 + y1 * sy]])
    dl.add_image(
        imgui.ImTextureRef(comp.glo),
        (ox + b[0, 0], oy + b[0, 1]),
        (ox + b[1, 0], oy + b[1, 1]),
        (x0 / w, 1.0 - y0 / h),
        (x1 / w, 1.0 - y1 / h),
    )


def _draw_boxes(
    app: PanelApp, dl: imgui.ImDrawList, view: ViewTransform, T_cam: np.ndarray, ox: float, oy: float
) -> None:
    from vispose.transforms import invert_T

    sess, st = app.session, app.state
    cam_T_world = invert_T(T_cam)
    for inst in sess.project.sorted_instances():
        if not st.display_of(inst.id).visible:
            continue
        verts = app.box_vertices(inst.model)
        world_T_obj = sess.project.world_T_obj(inst.id, sess.frame_name(st.frame))
        if world_T_obj is None:  # on a moving body with no pose in this frame
            continue
        T = cam_T_world @ world_T_obj
        pts = verts @ T[:3, :3].T + T[:3, 3]
        uv, ok = sess.camera.project_valid(pts)
        if not np.any(ok):
            continue
        uv = uv[ok]
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        a = view.image_to_screen([lo, hi])
        col = _col(object_color(inst.id))
        thickness = 2.0 if inst.id == st.selected else 1.0
        dl.add_rect((ox + a[0, 0], oy + a[0, 1]), (ox + a[1, 0], oy + a[1, 1]), col, 0.0, thickness)
        dl.add_text((ox + a[0, 0], oy + a[0, 1] - 16), col, inst.name)


def _draw_tags(
    app: PanelApp, dl: imgui.ImDrawList, view: ViewTransform, T_cam: F64 | None, ox: float, oy: float
) -> None:
    """Detected corners (yellow rings), their reprojection (cyan dots) and the error between (red)."""
    sess = app.session
    yellow, cyan, red = _col((0.1, 0.9, 1.0)), _col((1.0, 0.9, 0.2)), _col((0.2, 0.2, 1.0))
    labels: list[tuple[float, float, str]] = []
    if sess.tags is None:
        return
    for obs in sess.tags.observations(app.state.frame, T_cam, sess.camera):
        det = view.image_to_screen(obs.detected_uv) + (ox, oy)
        for k in range(4):
            if np.all(np.isfinite(det[k])):
                dl.add_circle((det[k, 0], det[k, 1]), 4.0, yellow, 0, 1.5)
        if obs.projected_uv is not None and obs.valid is not None:
            proj = view.image_to_screen(obs.projected_uv) + (ox, oy)
            for k in range(4):
                if obs.valid[k] and np.all(np.isfinite(det[k])):
                    dl.add_line((det[k, 0], det[k, 1]), (proj[k, 0], proj[k, 1]), red, 1.5)
                    dl.add_circle_filled((proj[k, 0], proj[k, 1]), 2.5, cyan)
        rms = obs.rms_px()
        label = f"tag {obs.tag_id}" + ("" if rms is None else f"  {rms:.1f} px")
        if np.all(np.isfinite(det[0])):
            labels.append((float(det[0, 0] + 6), float(det[0, 1] + 2), label))
    if labels:  # tags close together: their labels stacked, not over each other
        sizes = [(v.x, v.y) for v in (imgui.calc_text_size(t) for _, _, t in labels)]
        at = place_labels([(x, y) for x, y, _ in labels], sizes)
        for (x, y), (_, _, text) in zip(at, labels):
            dl.add_text((float(x), float(y)), yellow, text)


def _interact(app: PanelApp, view: ViewTransform, pos: imgui.ImVec2, w: float, h: float) -> None:
    st = app.state
    io = imgui.get_io()
    imgui.set_cursor_screen_pos(pos)
    buttons = (
        imgui.ButtonFlags_.mouse_button_left
        | imgui.ButtonFlags_.mouse_button_right
        | imgui.ButtonFlags_.mouse_button_middle
    )
    imgui.invisible_button("##canvas", (w, h), buttons)
    hovered = imgui.is_item_hovered()
    mouse = (float(io.mouse_pos.x - pos.x), float(io.mouse_pos.y - pos.y))
    if hovered and io.mouse_wheel != 0.0:
        if io.key_shift:
            app.call("wheel_object", float(io.mouse_wheel), bool(io.key_alt), gesture=("wheel", st.frame))
        else:
            st.view.zoom, st.view.center_uv = zoom_about(view, mouse, WHEEL_ZOOM ** float(io.mouse_wheel))
            st.view.fit = False
    if hovered and st.drag is None:
        if imgui.is_mouse_clicked(imgui.MouseButton_.left) and _place_click(app, view, mouse):
            return
        if imgui.is_mouse_clicked(imgui.MouseButton_.left):
            _start_object_drag(app, mouse, io)
        elif imgui.is_mouse_clicked(imgui.MouseButton_.right) or imgui.is_mouse_clicked(imgui.MouseButton_.middle):
            st.drag = DragState("pan", mouse, start_center=st.view.center_uv)
    drag = st.drag
    if drag is None:
        return
    down = any(
        imgui.is_mouse_down(b) for b in (imgui.MouseButton_.left, imgui.MouseButton_.right, imgui.MouseButton_.middle)
    )
    delta = np.array(mouse) - np.array(drag.start_screen)
    if float(np.hypot(*delta)) > 1.0:
        drag.moved = True
    if drag.kind == "pan":
        if drag.moved:
            start = ViewTransform(view.image_size, view.view_size, view.zoom, drag.start_center)
            st.view.center_uv = pan_by(start, (float(delta[0]), float(delta[1])))
            st.view.fit = False
    elif drag.moved and drag.start_world_T_obj is not None:
        if drag.kind == "roll":  # by the angle swept around the object's centre on screen
            pivot = _centre_on_screen(app, view, drag.start_world_T_obj)
            if pivot is not None:
                angle = swept_angle(pivot, drag.start_screen, mouse)
                app.call("drag_object", "roll", drag.start_world_T_obj, (angle / DRAG_RADIANS_PER_PX, 0.0), drag)
        elif drag.kind == "translate":
            app.call("drag_object", "translate", drag.start_world_T_obj, delta / view.zoom, drag)
        else:
            app.call("drag_object", drag.kind, drag.start_world_T_obj, delta, drag)
    if not down:
        st.drag = None


def _centre_on_screen(app: PanelApp, view: ViewTransform, world_T_obj: F64) -> np.ndarray | None:
    """Viewport position of an object's centre in the current frame (None off the image)."""
    T_cam = app.world_T_cam()
    if T_cam is None:
        return None
    c = (np.linalg.inv(T_cam) @ np.asarray(world_T_obj))[:3, 3]
    uv, ok = app.session.camera.project_valid(c[None])
    return view.image_to_screen(uv)[0] if ok[0] else None


def _mark_selection(
    app: PanelApp, dl: imgui.ImDrawList, view: ViewTransform, T_cam: F64 | None, ox: float, oy: float
) -> None:
    """A cross-hair and the name at the selected object's centre, whatever its draw mode."""
    sel = app.state.selected
    if sel is None or T_cam is None or sel not in app.project.instances:
        return
    world_T_obj = app.selected_pose()  # None: on a moving body with no pose in this frame
    xy = None if world_T_obj is None else _centre_on_screen(app, view, world_T_obj)
    if xy is None:
        return
    x, y = ox + float(xy[0]), oy + float(xy[1])
    col = _col((1.0, 1.0, 1.0))  # white on any object colour
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        dl.add_line((x + 5 * dx, y + 5 * dy), (x + 14 * dx, y + 14 * dy), col, 2.0)
    dl.add_text(
        (x + 8, y + 8), col, app.project.instance(sel).name + (" (locked)" if app.project.instance(sel).locked else "")
    )


def _place_click(app: PanelApp, view: ViewTransform, mouse: tuple[float, float]) -> bool:
    """A left click that places: "Add at click", or the image point of a point pair."""
    st = app.state
    uv = view.screen_to_image(np.array([mouse]))[0]
    if st.add_model is not None:
        model, st.add_model = st.add_model, None
        app.call("add_at_pixel", model, uv)
        return True
    if st.place is not None and st.place.pending_obj is not None:
        app.call("pick_image_point", uv)
        return True
    return False


def _start_object_drag(app: PanelApp, mouse: tuple[float, float], io: imgui.IO) -> None:
    st = app.state
    picked = app.select_at(mouse)
    if io.key_ctrl:
        target = st.selected
        T = app.selected_pose() if target is not None else None
        st.drag = DragState("roll" if io.key_shift else "rotate", mouse, T, target)
    else:
        target = picked if picked else None
        T = app.selected_pose() if target is not None else None
        st.drag = DragState("translate", mouse, T, target)
