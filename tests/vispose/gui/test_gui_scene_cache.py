"""The viewport's cached edit path draws exactly the pixels of the full render (headless EGL).

While one object is edited, :meth:`vispose.gui.scene.Scene.update_composite` draws only that
object over a cached layer holding the frame and the other objects. These tests move an object
through several edits and compare the composite, byte for byte, with a fresh scene drawing the
same state in one full pass: apart (the cached path is taken), overlapping another object (that
one is redrawn with it; with nothing left apart everything is drawn), in outline, solid and
translucent modes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import trimesh
from render_fixtures import CAM_612, off_axis, pose
from skips import headless_gl_or_skip

from vispose.gui.scene import Scene
from vispose.gui.viewport import ViewTransform, fit_zoom
from vispose.render import RenderObject

MODES = (("outline", 0.8), ("solid", 1.0), ("solid", 0.5))


@dataclass
class _Session:
    """What a scene reads of a session: the camera and the meshes by model name."""

    camera: Any

    def mesh(self, model: str) -> trimesh.Trimesh:
        if model == "box":
            return trimesh.creation.box((0.08, 0.03, 0.03))
        return trimesh.creation.cylinder(0.02, 0.1, sections=32)


@pytest.fixture(scope="module")
def ctx() -> Any:
    headless_gl_or_skip()
    from vispose.render.context import create_headless_context

    c = create_headless_context()
    yield c
    c.release()


def _frame() -> np.ndarray:
    rng = np.random.default_rng(3)
    return (rng.random((CAM_612.height, CAM_612.width, 3)) * 255).astype(np.uint8)


def _objects(scene: Scene, poses: dict[int, np.ndarray], mode: str, alpha: float) -> list[RenderObject]:
    colours = {1: (0.2, 0.9, 0.2), 2: (0.2, 0.4, 1.0), 3: (1.0, 0.6, 0.2)}
    return [
        RenderObject(scene.handle("box" if i != 2 else "cyl"), poses[i], i, colours[i], alpha, mode)
        for i in sorted(poses)
    ]


def _composite(
    scene: Scene, view: ViewTransform, objects: list[RenderObject], image: np.ndarray, step: int, moving: int | None
) -> bytes:
    scene.update_composite(view, np.eye(4), objects, ("frame", 0), image, ("state", step), moving=moving)
    return scene.displayed().tobytes()  # the frame, and the composite over the objects' region


@pytest.mark.parametrize("mode,alpha", MODES)
@pytest.mark.parametrize("zoom", [None, 2.0])
def test_cached_edit_path_draws_the_full_render(ctx: Any, mode: str, alpha: float, zoom: float | None) -> None:
    session = _Session(CAM_612)
    image = _frame()
    size = (CAM_612.width, CAM_612.height)
    z, c = fit_zoom(size, (500.0, 420.0))
    view = ViewTransform(size, (500.0, 420.0), z if zoom is None else zoom, c if zoom is None else (250.0, 250.0))
    poses = {
        1: pose((-0.2, 0.0, 0.5), (0.3, 0.5, 0.0)),
        2: pose((0.0, 0.0, 0.6), (0.0, 0.4, 0.2)),
        3: pose((0.2, -0.02, 0.5)),
    }
    cached, reference = Scene(ctx, session), Scene(ctx, session)
    try:
        taken = 0
        # object 1 moves right in steps: apart from the others, then over object 2, then back
        for step, dx in enumerate((0.0, 0.004, 0.008, 0.012, 0.17, 0.2, 0.004, 0.0)):
            moved = dict(poses)
            moved[1] = poses[1].copy()
            moved[1][0, 3] += dx
            got = _composite(cached, view, _objects(cached, moved, mode, alpha), image, step, moving=1)
            taken += int(cached.timings["composite_cached"])
            fresh = Scene(ctx, session)
            try:
                want = _composite(fresh, view, _objects(fresh, moved, mode, alpha), image, step, moving=None)
                assert fresh.timings["composite_cached"] == 0.0
            finally:
                fresh.release()
            diff = np.frombuffer(got, np.uint8) != np.frombuffer(want, np.uint8)
            assert not diff.any(), f"step {step} (dx {dx}): {int(diff.sum())} bytes differ from the full render"
        assert taken >= 3, "the cached path was never taken while the object stayed apart"
        assert cached.timings["static_renders"] <= 3.0  # the rest is not redrawn at every edit
    finally:
        cached.release()
        reference.release()


def test_selection_change_and_overlap_fall_back(ctx: Any) -> None:
    session = _Session(CAM_612)
    image = _frame()
    size = (CAM_612.width, CAM_612.height)
    z, c = fit_zoom(size, (500.0, 420.0))
    view = ViewTransform(size, (500.0, 420.0), z, c)
    scene = Scene(ctx, session)
    try:
        apart = {1: pose((-0.2, 0.0, 0.5)), 2: pose((0.2, 0.0, 0.5))}
        over = {1: pose((0.19, 0.0, 0.5)), 2: pose((0.2, 0.0, 0.5))}
        _composite(scene, view, _objects(scene, apart, "solid", 1.0), image, 0, moving=1)
        assert scene.timings["composite_cached"] == 0.0  # the first edit renders everything
        _composite(scene, view, _objects(scene, over, "solid", 1.0), image, 1, moving=1)
        assert scene.timings["composite_cached"] == 0.0  # overlapping, nothing apart: everything again
        _composite(scene, view, _objects(scene, apart, "solid", 1.0), image, 2, moving=2)
        assert scene.timings["composite_cached"] == 0.0  # another object moves: its rest is new
        scene.cache_static = False
        _composite(scene, view, _objects(scene, apart, "solid", 1.0), image, 3, moving=2)
        assert scene.timings["composite_cached"] == 0.0
    finally:
        scene.release()


def test_focus_view_cache_draws_the_full_render(ctx: Any) -> None:
    """The focus view (:meth:`Scene.draw_small` with a moving object) takes the same path."""
    session = _Session(CAM_612)
    image = _frame()
    poses = {1: pose((-0.2, 0.0, 0.5), (0.3, 0.5, 0.0)), 2: pose((0.2, 0.0, 0.5))}
    scene = Scene(ctx, session)
    try:
        taken = 0
        for step, dx in enumerate((0.0, 0.005, 0.01, 0.015)):
            moved = dict(poses)
            moved[1] = poses[1].copy()
            moved[1][0, 3] += dx
            scene.draw_small(scene.focus, CAM_612, np.eye(4), _objects(scene, moved, "outline", 0.8), image, step, 1)
            taken += int(scene.timings.get("static_renders", 0.0) > 0)
            assert scene.focus.texture is not None
            got = bytes(scene.focus.texture.read())
            fresh = Scene(ctx, session)
            try:
                fresh.draw_small(fresh.focus, CAM_612, np.eye(4), _objects(fresh, moved, "outline", 0.8), image, step)
                assert fresh.focus.texture is not None
                assert got == bytes(fresh.focus.texture.read()), f"step {step}"
            finally:
                fresh.release()
        assert taken >= 2
    finally:
        scene.release()


def test_small_views_between_edits_leave_the_composite_right(ctx: Any) -> None:
    """Each edit frame also draws the focus view and thumbnails (other sizes, other images):
    the composite, which keeps its frame uploaded while dragging, still draws the full render
    (a thumbnail of the composite's own size over another image included)."""
    session = _Session(CAM_612)
    image = _frame()
    poses = {1: pose((-0.2, 0.0, 0.5), (0.3, 0.5, 0.0)), 2: pose((0.2, 0.0, 0.5))}
    size = (CAM_612.width, CAM_612.height)
    view = ViewTransform(size, (500.0, 420.0), *fit_zoom(size, (500.0, 420.0)))
    scene = Scene(ctx, session)
    try:
        _composite(scene, view, _objects(scene, poses, "outline", 0.8), image, -1, None)
        assert scene.composite.texture is not None
        small = CAM_612.resized(*scene.composite.texture.size)
        other = np.ascontiguousarray(np.roll(_frame(), 40, axis=1)[: small.height, : small.width])
        for step, dx in enumerate((0.0, 0.005, 0.01, 0.015)):
            moved = dict(poses)
            moved[1] = poses[1].copy()
            moved[1][0, 3] += dx
            objs = _objects(scene, moved, "outline", 0.8)
            got = _composite(scene, view, objs, image, step, 1)
            if step == 0:
                scene.draw_small(scene.focus, CAM_612, np.eye(4), objs, image, ("focus", step), 1)
            scene.draw_small(scene.thumb(0), small, np.eye(4), objs, other, ("thumb", step))
            fresh = Scene(ctx, session)
            try:
                assert got == _composite(fresh, view, _objects(fresh, moved, "outline", 0.8), image, step, None)
            finally:
                fresh.release()
        # and the composite drawn in full after them (the selection cleared) is right too
        got = _composite(scene, view, _objects(scene, moved, "outline", 0.8), image, 99, None)
        fresh = Scene(ctx, session)
        try:
            assert got == _composite(fresh, view, _objects(fresh, moved, "outline", 0.8), image, 99, None)
            # a thumbnail over another image of the same size shows that image, not the last one
            third = np.ascontiguousarray(other[::-1])
            objs = _objects(scene, moved, "outline", 0.8)
            scene.draw_small(scene.thumb(0), small, np.eye(4), objs, third, ("thumb", "third"))
            fresh.draw_small(fresh.thumb(0), small, np.eye(4), _objects(fresh, moved, "outline", 0.8), third, 0)
            assert scene.thumb(0).texture is not None and fresh.thumb(0).texture is not None
            assert bytes(scene.thumb(0).texture.read()) == bytes(fresh.thumb(0).texture.read())
        finally:
            fresh.release()
    finally:
        scene.release()


def test_opaque_textures_are_the_live_views(ctx: Any) -> None:
    """The window draws these textures without blending (vispose/gui/backend.py): each is a
    view the scene draws, every pixel of it opaque, and released layers leave the set."""
    from vispose.gui.scene import Layer

    session = _Session(CAM_612)
    image = _frame()
    size = (CAM_612.width, CAM_612.height)
    view = ViewTransform(size, (500.0, 420.0), *fit_zoom(size, (500.0, 420.0)))
    poses = {1: pose((-0.2, 0.0, 0.5), (0.3, 0.5, 0.0)), 2: pose((0.2, 0.0, 0.5))}
    scene = Scene(ctx, session)
    try:
        assert scene.opaque_textures() == set()  # nothing allocated yet
        for mode, alpha in MODES:
            objs = _objects(scene, poses, mode, alpha)
            _composite(scene, view, objs, image, hash((mode, alpha)), moving=None)
            scene.draw_small(scene.focus, CAM_612, np.eye(4), objs, image, ("focus", mode, alpha), 1)
            strip = Layer(ctx)  # a layer of the panels' own (the depth strip's)
            small = CAM_612.resized(160, 128)
            thumb = np.ascontiguousarray(image[:128, :160])
            scene.draw_small(strip, small, np.eye(4), objs, thumb, ("strip", mode))
            scene.update_underlay(("frame", 0), image)
            opaque = scene.opaque_textures()
            for layer in (scene.composite, scene.frame_layer, scene.focus, strip, scene.underlay):
                assert layer.texture is not None and layer.glo in opaque
            for layer in (scene.composite, scene.focus, strip):
                assert layer.texture is not None
                w, h = layer.texture.size
                rgba = np.frombuffer(layer.texture.read(), np.uint8).reshape(h, w, 4)[::-1]
                if layer is scene.composite:  # only its region is shown, over the frame
                    assert scene.composite_region is not None
                    x0, y0, x1, y1 = scene.composite_region
                    rgba = rgba[y0:y1, x0:x1]
                assert np.all(rgba[:, :, 3] == 255), (mode, alpha)
            for layer in (scene.underlay, scene.frame_layer):  # frames: BGR bytes shown as RGB
                assert layer.texture is not None and layer.texture.swizzle == "BGR1"
            glo = strip.glo
            strip.release()
            assert glo not in scene.opaque_textures()
    finally:
        scene.release()


@pytest.mark.parametrize("mode,alpha", MODES)
def test_frame_under_the_objects_region_is_the_full_render(ctx: Any, mode: str, alpha: float) -> None:
    """The viewport shows the frame with the composite over the objects' region only: that
    picture is, byte for byte, the renderer's full render of the same view (no object pixel,
    outline or translucent one, falls outside the region), and most of the view is the frame."""
    from vispose.gui.crop_plan import plan_crop
    from vispose.render import Renderer

    session = _Session(CAM_612)
    image = _frame()
    size = (CAM_612.width, CAM_612.height)
    view = ViewTransform(size, (500.0, 420.0), *fit_zoom(size, (500.0, 420.0)))
    poses = {
        1: pose((-0.2, 0.0, 0.5), (0.3, 0.5, 0.0)),
        2: pose((0.05, 0.02, 0.6), (0.0, 0.4, 0.2)),
        3: pose(off_axis(0.4, 85, 200), (0.2, 0.1, 0.3)),  # at the rim
    }
    scene = Scene(ctx, session)
    try:
        objs = _objects(scene, poses, mode, alpha)
        got = np.frombuffer(_composite(scene, view, objs, image, 0, moving=None), np.uint8)
        plan = plan_crop(view, CAM_612)
        assert plan is not None and scene.composite_region is not None
        x0, y0, x1, y1 = scene.composite_region
        assert (x1 - x0) * (y1 - y0) < 0.5 * plan.width * plan.height
        crop_cam = scene._crop_camera(plan)
        # offscreen at the window's tolerance: the same pieces as on screen
        ref = Renderer(crop_cam, ctx=ctx, tolerance_px=scene.renderer.screen_settings.tolerance_px)
        try:
            refs = [
                RenderObject(
                    ref.upload(session.mesh("box" if o.object_id != 2 else "cyl")),
                    o.world_T_obj,
                    o.object_id,
                    o.color,
                    o.alpha,
                    o.mode,
                )
                for o in objs
            ]
            scaled = scene._scaled_frame(("frame", 0), image, plan)
            bg = np.ascontiguousarray(scaled[plan.y0 : plan.y0 + plan.height, plan.x0 : plan.x0 + plan.width])
            full = ref.render(np.eye(4), refs, bg).color[:, :, ::-1]  # BGR -> RGB
        finally:
            ref.release()
        assert np.array_equal(got.reshape(full.shape), full)
    finally:
        scene.release()


def test_nothing_in_view_shows_the_frame_alone(ctx: Any) -> None:
    from vispose.gui.crop_plan import plan_crop
    from vispose.gui.viewport import shrink

    session = _Session(CAM_612)
    image = _frame()
    size = (CAM_612.width, CAM_612.height)
    view = ViewTransform(size, (500.0, 420.0), *fit_zoom(size, (500.0, 420.0)))
    scene = Scene(ctx, session)
    try:
        behind = {1: pose((0.0, 0.0, -0.5)), 2: pose((0.1, 0.0, -0.6))}
        objs = _objects(scene, behind, "outline", 0.8)
        shown = np.frombuffer(_composite(scene, view, objs, image, 0, None), np.uint8)
        assert scene.composite_region is None
        plan = plan_crop(view, CAM_612)
        assert plan is not None
        frame = shrink(image, plan.scaled_size)[plan.y0 : plan.y0 + plan.height, plan.x0 : plan.x0 + plan.width]
        assert np.array_equal(shown.reshape(frame.shape), frame[:, :, ::-1])  # the frame, as RGB
    finally:
        scene.release()
