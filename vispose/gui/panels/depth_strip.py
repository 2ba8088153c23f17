"""Depth check: the selected object's focus crop in N frames spread over the sequence.

A pose can look pixel-perfect in one frame and still be centimetres off along that frame's
viewing ray. Side by side, the same object seen from N other viewpoints (gnomonic crops, as in
the focus view, with the current pose drawn) disagrees at once. The crops redraw a couple per
GUI frame while editing (live), and the panel shows the object's consistency figure: the mean
outline-to-edge distance over those frames (``Measure``, or after Refine).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from imgui_bundle import imgui

from vispose.gui.focus_view import focus_camera, virtual_image
from vispose.gui.panel_app import PanelApp
from vispose.gui.panels.menu import remember
from vispose.gui.panels.place_panel import draw_consistency
from vispose.gui.viewport import enhance

RENDERS_PER_FRAME = 2
MIN_FRAMES, MAX_FRAMES = 4, 8


def strip_frames(app: PanelApp, sel: int, n: int) -> list[int]:
    """The N frames of the strip for object ``sel`` (kept while the selection and its pose stay)."""
    from vispose.project.outline import choose_frames, sample_points

    sess = app.session
    inst = sess.project.instance(sel)
    cache = app.__dict__.setdefault("_depth_frames", {})
    key = (sel, n, inst.model, np.round(np.asarray(inst.world_T_obj)[:3, 3], 2).tobytes())
    if key not in cache:
        cache.clear()
        names = sess.inputs.sequence.frames
        cands = [
            i
            for i in sess.posed_frames()
            if not sess.project.is_frame_excluded(names[i]) and not sess.project.is_object_excluded(names[i], sel)
        ]
        pts = sample_points(sess.mesh(inst.model))
        project = sess.project
        others = [(o.id, sample_points(sess.mesh(o.model))) for o in project.sorted_instances() if o.id != sel]

        def others_in(i: int) -> list[tuple[Any, Any]]:
            """The other objects at their pose in frame ``i`` (one on a moving body at its pose
            there, absent where its body has none)."""
            poses = [(project.world_T_obj(oid, names[i]), pts_o) for oid, pts_o in others]
            return [(T, pts_o) for T, pts_o in poses if T is not None]

        T_cams = [sess.world_T_cam(i) for i in range(sess.n_frames)]
        cache[key] = choose_frames(sess.camera, T_cams, cands, np.asarray(inst.world_T_obj), pts, n, others_in)
    return list(cache[key])


def draw_depth_strip(app: PanelApp) -> None:
    from vispose.gui.scene import Layer

    st, sess, scene = app.state, app.session, app.scene
    if not imgui.begin("Depth check")[0]:
        imgui.end()
        return
    sel = st.selected
    if sel is None or sel not in sess.project.instances:
        imgui.text_wrapped("Select an object: it is shown here from several frames of the sequence.")
        imgui.end()
        return
    body = sess.project.instance(sel).body
    if body is not None:
        imgui.text_wrapped(f"The object moves with body {body}: the depth check is for static objects.")
        imgui.end()
        return
    imgui.set_next_item_width(100)
    _, st.depth_frames = imgui.slider_int("views", st.depth_frames, MIN_FRAMES, MAX_FRAMES)
    imgui.same_line()
    if imgui.button("Measure"):
        app.call("measure_consistency")
    remember(app, "depth:measure")
    imgui.same_line()
    _, st.auto_measure = imgui.checkbox("after each edit", st.auto_measure)
    draw_consistency(app, sel)
    frames = strip_frames(app, sel, st.depth_frames)
    if not frames:
        imgui.text_wrapped("The object is not fully in view in any posed frame.")
        imgui.end()
        return
    layers: dict[int, Any] = app.__dict__.setdefault("_depth_layers", {})
    for i in [k for k in layers if k not in frames]:
        layers.pop(i).release()
    avail = imgui.get_content_region_avail()
    size = int(max(64, min(220, (avail.x - 8 * len(frames)) / len(frames), avail.y - 30)))
    inst = sess.project.instance(sel)
    diameter = sess.inputs.model_info(inst.model).model_diameter()
    state_key = (id(sess.project), sess.stack.state, st.display_key(), st.view.enhancement.key(), size)
    budget = 0 if scene.busy else RENDERS_PER_FRAME
    objs = None
    for k, i in enumerate(frames):
        layer = layers.get(i)
        if layer is None:
            layer = layers[i] = Layer(scene.ctx)
        key = (i, sel, state_key)
        T_cam = sess.world_T_cam(i)
        img = sess.prefetcher.request(i, 1.0)
        if img is not None and T_cam is not None and layer.key != key and budget > 0:
            vcam = focus_camera(inst.world_T_obj, T_cam, diameter, size)
            view_img = enhance(virtual_image(img, sess.camera, vcam), st.view.enhancement)
            if objs is None:
                objs = scene.render_objects(st, sess.frame_name(i))
            scene.draw_small(layer, vcam.camera, np.asarray(T_cam) @ vcam.cam_T_virt, objs, view_img, key)
            budget -= 1
        if k:
            imgui.same_line()
        imgui.begin_group()
        if layer.texture is not None:
            if imgui.image_button(f"##depth{i}", imgui.ImTextureRef(layer.glo), (size, size), (0, 1), (1, 0)):
                app.call("goto", i)
            remember(app, f"depth:{i}")
        else:
            imgui.button(f"loading##depth{i}", (size, size))
        imgui.text(f"{'> ' if i == st.frame else ''}frame {i}")
        imgui.end_group()
    imgui.end()


__all__ = ["draw_depth_strip", "strip_frames"]
