"""Depth check: the selected object's focus crop in N frames spread over the sequence.

A pose can look pixel-perfect in one frame and still be centimetres off along that frame's
viewing ray (an object on a moving body too: each crop shows it, and every other object, at its
pose in that frame). Side by side, the same object seen from N other viewpoints (gnomonic crops, as in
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
    """The N frames of the strip for object ``sel`` (kept while the selection and its pose stay).
    An object on a moving body is chosen for in its body's frame (its ``body_T_obj`` seen by each
    frame's ``body_T_cam``, frames without a body pose left out), as refine chooses."""
    from vispose.project.outline import choose_frames, sample_points
    from vispose.transforms import invert_T

    sess = app.session
    project = sess.project
    inst = project.instance(sel)
    cache = app.__dict__.setdefault("_depth_frames", {})
    key = (sel, n, inst.model, np.round(np.asarray(inst.pose)[:3, 3], 2).tobytes())
    if key not in cache:
        cache.clear()
        names = sess.inputs.sequence.frames
        cands = [
            i
            for i in sess.posed_frames()
            if not project.is_frame_excluded(names[i]) and not project.is_object_excluded(names[i], sel)
        ]
        pts = sample_points(sess.mesh(inst.model))
        others = [(o.id, sample_points(sess.mesh(o.model))) for o in project.sorted_instances() if o.id != sel]

        def ref_T_world(i: int) -> Any:
            """The frame ``sel``'s pose is in, seen in frame ``i``: the world, or its body there."""
            if inst.body is None:
                return np.eye(4)
            world_T_body = project.world_T_body(inst.body, names[i])
            return None if world_T_body is None else invert_T(world_T_body)

        refs = [ref_T_world(i) for i in range(sess.n_frames)]

        def others_in(i: int) -> list[tuple[Any, Any]]:
            """The other objects at their pose in frame ``i`` (one on a moving body at its pose
            there, absent where its body has none), in ``sel``'s frame."""
            poses = [(project.world_T_obj(oid, names[i]), pts_o) for oid, pts_o in others]
            return [(refs[i] @ T, pts_o) for T, pts_o in poses if T is not None and refs[i] is not None]

        T_cams = [
            None if (W := sess.world_T_cam(i)) is None or refs[i] is None else refs[i] @ W for i in range(sess.n_frames)
        ]
        cache[key] = choose_frames(sess.camera, T_cams, cands, np.asarray(inst.pose), pts, n, others_in)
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
    for k, i in enumerate(frames):
        layer = layers.get(i)
        if layer is None:
            layer = layers[i] = Layer(scene.ctx)
        key = (i, sel, state_key)
        T_cam = sess.world_T_cam(i)
        world_T_obj = sess.project.world_T_obj(sel, sess.frame_name(i))  # per frame on a moving body
        img = sess.prefetcher.request(i, 1.0)
        if img is not None and T_cam is not None and world_T_obj is not None and layer.key != key and budget > 0:
            vcam = focus_camera(world_T_obj, T_cam, diameter, size)
            view_img = enhance(virtual_image(img, sess.camera, vcam), st.view.enhancement)
            objs = scene.render_objects(st, sess.frame_name(i))  # every object at its pose in this frame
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
