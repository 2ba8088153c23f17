"""The focus view: the virtual perspective camera centred on the selected object, with a gizmo.

The view is the gnomonic projection of the fisheye image about the object centre's viewpoint
``(theta0, phi0)`` (:mod:`vispose.spherical`, the paper's Eqs. 9-17): a real pinhole camera in
which straight edges look straight. The model is drawn in it by the same renderer (pinhole
model), and ImGuizmo works there because its view and projection matrices are exactly those
of that pinhole (:func:`gl_view_matrix`, :func:`gl_projection`).

While the gizmo is in use the virtual camera is frozen (otherwise it would follow the object
and the gizmo would chase itself).
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from vispose.camera import CameraModel
from vispose.gui.panel_app import PanelApp
from vispose.gui.viewport import enhance
from vispose.spherical import VirtualCamera, make_virtual_camera, perspective_maps, viewpoint
from vispose.transforms import invert_T, make_T, orthonormalize
from vispose.typing import F64

#: OpenCV camera axes (x right, y down, z forward) to OpenGL's (x right, y up, z backward).
GL_T_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def gl_view_matrix(virt_T_world: ArrayLike) -> F64:
    """OpenGL view matrix (4, 4) of a camera whose OpenCV pose is ``virt_T_world``."""
    return GL_T_CV @ np.asarray(virt_T_world, dtype=np.float64)


def gl_projection(camera: CameraModel, near: float = 0.01, far: float = 100.0) -> F64:
    """OpenGL projection (4, 4) reproducing ``camera``'s pinhole pixels (distortion ignored):
    a point projecting to OpenCV pixel ``(u, v)`` lands at NDC ``x = 2 (u + 0.5) / W - 1``,
    ``y = 1 - 2 (v + 0.5) / H``."""
    W, H = camera.width, camera.height
    fx, fy, cx, cy = camera.fx, camera.fy, camera.cx, camera.cy
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / W
    P[0, 2] = 1.0 - 2.0 * (cx + 0.5) / W
    P[1, 1] = 2.0 * fy / H
    P[1, 2] = 2.0 * (cy + 0.5) / H - 1.0
    P[2, 2] = -(far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = -1.0
    return P


def to_gizmo(m: ArrayLike) -> Any:
    """A ``Matrix16`` (column-major float32) for ImGuizmo."""
    from imgui_bundle import imguizmo

    return imguizmo.im_guizmo.Matrix16(np.asarray(m, dtype=np.float64).T.ravel().astype(np.float32).tolist())


def from_gizmo(m16: Any) -> F64:
    """The rigid 4x4 of an ImGuizmo matrix (rotation re-orthonormalized, scale dropped)."""
    M = np.asarray(m16.values, dtype=np.float64).reshape(4, 4).T
    return make_T(orthonormalize(M[:3, :3]), M[:3, 3])


def auto_focal(range_m: float, diameter_m: float, size_px: int, fill: float = 0.6) -> float:
    """Focal length (px) that makes an object of ``diameter_m`` at ``range_m`` span ``fill`` of the view."""
    angle = 2.0 * math.atan2(0.5 * max(diameter_m, 1e-3), max(range_m, 1e-3))
    f = fill * size_px / (2.0 * math.tan(0.5 * angle))
    return float(min(max(f, 50.0), 20000.0))


#: Length of the focus view's gizmo arrows on screen (pixels), whatever the view's size.
GIZMO_PX = 70.0


def gizmo_clip_size(view_px: int) -> float:
    """ImGuizmo's size (a fraction of the clip space, 2 across the view) giving arrows of about
    :data:`GIZMO_PX` pixels in a view ``view_px`` wide (its rings then stay apart)."""
    return float(min(0.6, max(0.15, 2.0 * GIZMO_PX / max(float(view_px), 1.0))))


def focus_camera(
    world_T_obj: ArrayLike, world_T_cam: ArrayLike, diameter_m: float, size: int, zoom: float = 1.0
) -> VirtualCamera:
    """The virtual camera looking at the object centre, sized to frame the object."""
    c_cam = (invert_T(world_T_cam) @ np.asarray(world_T_obj, dtype=np.float64))[:3, 3]
    theta0, phi0 = viewpoint(c_cam)
    f = auto_focal(float(np.linalg.norm(c_cam)), diameter_m, size) * zoom
    return make_virtual_camera(float(theta0), float(phi0), (size, size), f)


def follow_camera(
    previous: VirtualCamera | None,
    world_T_obj: ArrayLike,
    world_T_cam: ArrayLike,
    diameter_m: float,
    size: int,
    zoom: float = 1.0,
    slack: float = 0.15,
) -> VirtualCamera:
    """:func:`focus_camera`, but keeping ``previous`` while the object's centre stays within
    ``slack`` of the view's size from its centre and its framing focal within ``slack`` of the
    previous one: small edits then move the model in a still view (the frame's resampling is
    reused) instead of re-centring, and so resampling, at every step."""
    fresh = focus_camera(world_T_obj, world_T_cam, diameter_m, size, zoom)
    if previous is None or previous.size != fresh.size or abs(previous.focal / fresh.focal - 1.0) > slack:
        return fresh
    c_cam = (invert_T(world_T_cam) @ np.asarray(world_T_obj, dtype=np.float64))[:3, 3]
    c_virt = previous.virt_R_cam @ c_cam
    if c_virt[2] <= 1e-6:
        return fresh
    cam = previous.camera
    u, v = cam.fx * c_virt[0] / c_virt[2] + cam.cx, cam.fy * c_virt[1] / c_virt[2] + cam.cy
    if max(abs(u - cam.cx), abs(v - cam.cy)) > slack * size:
        return fresh
    return previous


def virtual_image(image_bgr: NDArray[np.uint8], fisheye_cam: CameraModel, vcam: VirtualCamera) -> NDArray[np.uint8]:
    """The virtual view's image: the (display) frame resampled through the gnomonic maps."""
    cam = fisheye_cam
    if (image_bgr.shape[1], image_bgr.shape[0]) != (cam.width, cam.height):
        cam = cam.scaled(image_bgr.shape[1] / cam.width)
    map_x, map_y = perspective_maps(cam, vcam, cache=False)
    out = cv2.remap(image_bgr, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    return np.asarray(out, dtype=np.uint8)


def draw_focus_panel(app: PanelApp) -> None:
    """The "Focus view" window (see the module docstring)."""
    from imgui_bundle import imgui, imguizmo

    gz = imguizmo.im_guizmo
    st, sess, scene = app.state, app.session, app.scene
    opened = imgui.begin("Focus view", None, imgui.WindowFlags_.no_scrollbar)[0]
    if not opened:
        imgui.end()
        return
    sel, T_cam, T_obj = st.selected, app.world_T_cam(), app.selected_pose()
    image = sess.prefetcher.best(st.frame)  # full resolution when paused, reduced while playing
    if sel is None or T_cam is None or T_obj is None or image is None:
        imgui.text_wrapped("Select an object on a posed frame to see it in the perspective view.")
        imgui.end()
        return
    if imgui.radio_button("translate", app.gizmo_op == "translate"):
        app.gizmo_op = "translate"
    imgui.same_line()
    if imgui.radio_button("rotate", app.gizmo_op == "rotate"):
        app.gizmo_op = "rotate"
    imgui.same_line()
    _, app.gizmo_local = imgui.checkbox("local axes", app.gizmo_local)
    imgui.same_line()
    imgui.set_next_item_width(90)
    _, st.focus_zoom = imgui.slider_float("zoom", st.focus_zoom, 0.3, 3.0, "%.2fx")
    avail = imgui.get_content_region_avail()
    size = int(max(64, min(avail.x, avail.y, 800)))
    using = gz.is_using()
    vcam = app.focus_lock if (using and app.focus_lock is not None) else None
    if vcam is None or vcam.size != (size, size):
        diameter = sess.inputs.model_info(sess.project.instance(sel).model).model_diameter()
        follow = (sel, st.frame, st.focus_zoom)
        previous = app.focus_follow[1] if app.focus_follow is not None and app.focus_follow[0] == follow else None
        vcam = follow_camera(previous, T_obj, T_cam, diameter, size, st.focus_zoom)
        app.focus_follow = (follow, vcam)
    world_T_virt = np.asarray(T_cam) @ vcam.cam_T_virt
    app.focus_view_camera = (vcam, world_T_virt)  # what the focus view shows (picking, tests)
    objs = scene.render_objects(st, sess.frame_name(st.frame))
    key = (
        "focus",
        st.frame,
        vcam.theta0,
        vcam.phi0,
        vcam.focal,
        size,
        id(sess.project),
        sess.stack.state,
        st.display_key(),
        st.view.enhancement.key(),
    )
    # on a frame switch the main viewport goes first; the focus view follows on the next frame
    shown = scene.focus.key
    defer = scene.busy and isinstance(shown, tuple) and shown[1] != st.frame and not using
    if scene.focus.key != key and not defer:
        view_key = (vcam.theta0, vcam.phi0, vcam.focal, size, st.view.enhancement.key())
        cached = app.focus_image
        if cached is not None and cached[0] is image and cached[1] == view_key:
            view_img = cached[2]  # the same view of the same frame: only the models changed
        else:
            view_img = enhance(virtual_image(image, sess.camera, vcam), st.view.enhancement)  # display only
            app.focus_image = (image, view_key, view_img)
        scene.draw_small(scene.focus, vcam.camera, world_T_virt, objs, view_img, key, moving=sel)
    pos = imgui.get_cursor_screen_pos()
    imgui.image(imgui.ImTextureRef(scene.focus.glo), (size, size), (0, 1), (1, 0))
    a = imgui.get_item_rect_min()
    app.widgets["focus:image"] = (float(a.x), float(a.y), float(a.x) + size, float(a.y) + size)
    gz.set_drawlist()
    gz.set_rect(pos.x, pos.y, float(size), float(size))
    view = to_gizmo(gl_view_matrix(invert_T(world_T_virt)))
    proj = to_gizmo(gl_projection(vcam.camera))
    obj = to_gizmo(T_obj)
    op = gz.OPERATION.translate if app.gizmo_op == "translate" else gz.OPERATION.rotate
    gz.set_gizmo_size_clip_space(gizmo_clip_size(size))
    mode = gz.MODE.local if app.gizmo_local else gz.MODE.world
    picking = app.state.place is not None  # while picking model points the gizmo is hidden
    if not picking and gz.manipulate(view, proj, op, mode, obj):
        app.focus_lock = vcam
        app.call("set_pose", sel, from_gizmo(obj), ("gizmo", sel, id(app.focus_lock)))
    if not gz.is_using():
        app.focus_lock = None
    _pick_model_point(app, vcam, world_T_virt, T_obj, (float(a.x), float(a.y)), size, not picking and gz.is_over())
    imgui.end()


def _pick_model_point(
    app: PanelApp,
    vcam: VirtualCamera,
    world_T_virt: F64,
    T_obj: F64,
    origin: tuple[float, float],
    size: int,
    over_gizmo: bool,
) -> None:
    """While placing from point pairs: a click in the focus view picks the model vertex under
    it (snapped), and the picked points are marked."""
    from imgui_bundle import imgui

    from vispose.gui.picking import snap_to_vertex

    place = app.state.place
    if place is None:
        return
    sess = app.session
    virt_T_obj = invert_T(world_T_virt) @ np.asarray(T_obj)
    dl = imgui.get_window_draw_list()
    col = imgui.get_color_u32((1.0, 0.5, 0.1, 1.0))
    pts = [c.point_obj for c in place.clicks] + ([place.pending_obj] if place.pending_obj is not None else [])
    for n, p in enumerate(pts):
        uv, ok = vcam.camera.project_valid((virt_T_obj[:3, :3] @ np.asarray(p) + virt_T_obj[:3, 3])[None])
        if ok[0]:
            xy = (origin[0] + float(uv[0, 0]), origin[1] + float(uv[0, 1]))
            dl.add_circle(xy, 6.0, col, 0, 2.0)
            dl.add_text((xy[0] + 7, xy[1] - 7), col, str(n + 1))
    io = imgui.get_io()
    mx, my = io.mouse_pos.x - origin[0], io.mouse_pos.y - origin[1]
    if over_gizmo or not (0 <= mx < size and 0 <= my < size) or not imgui.is_mouse_clicked(imgui.MouseButton_.left):
        return
    verts = np.asarray(sess.mesh(sess.project.instance(place.object_id).model).vertices)
    p = snap_to_vertex(vcam.camera, virt_T_obj, verts, (mx, my))
    if p is None:
        app.say("no model vertex there: click on the model in the focus view")
    else:
        app.call("pick_model_point", p)
        app.say(f"model point ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m: now click it in the image")


__all__ = [
    "GL_T_CV",
    "auto_focal",
    "draw_focus_panel",
    "focus_camera",
    "from_gizmo",
    "gl_projection",
    "gl_view_matrix",
    "to_gizmo",
    "virtual_image",
]
