"""GL resources of the annotator window: frame textures, the model overlay, picking.

The viewport shows, at the zoom/pan transform:

* the *composite*, for exactly the part of the image on screen and at screen resolution (a
  cropped, scaled copy of the calibrated camera, so its cost follows the window size, not the
  5 MP frame): that part of the frame (:attr:`Scene.frame_layer`) and over it, in the objects'
  region only, the models drawn through the fisheye model by
  :meth:`vispose.render.Renderer.draw_to_framebuffer`. It is re-rendered only when its inputs
  change (frame, poses, display settings, visible region), and drawn at its own image
  rectangle, so a stale composite stays in place while a pan is in progress;
* the *underlay*: the current frame (display-enhanced, reduced when zoomed out), uploaded only
  when the composite cannot show it (a frame without a camera pose).

The renderer only reads state; nothing here edits the project.
"""

from __future__ import annotations

import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass, replace
from typing import Any

import moderngl
import numpy as np

from vispose.camera import CameraModel
from vispose.gui.crop_plan import CropPlan, crop_camera, display_scale, plan_crop
from vispose.gui.state import GuiState, object_color
from vispose.gui.viewport import ViewTransform, enhance, shrink
from vispose.render import Renderer, RenderObject
from vispose.render.bounds import Rect, union
from vispose.typing import F64, U8


def _pad(rect: Rect | None, px: int, size: tuple[int, int]) -> Rect | None:
    """``rect`` grown by ``px`` on each side, within an image of ``size``."""
    if rect is None:
        return None
    return (max(0, rect[0] - px), max(0, rect[1] - px), min(size[0], rect[2] + px), min(size[1], rect[3] + px))


def _objects_key(objects: list[RenderObject]) -> tuple[object, ...]:
    """What the pixels of a list of objects depend on: meshes, poses and display settings."""
    return tuple(
        (id(o.mesh), o.object_id, o.world_T_obj.tobytes(), o.color, o.alpha, o.mode, o.visible) for o in objects
    )


class Layer:
    """A texture (and framebuffer) of a given size, reallocated only when the size changes."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.texture: moderngl.Texture | None = None
        self.fbo: moderngl.Framebuffer | None = None
        self.key: object = None
        self.rect: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def ensure(self, size: tuple[int, int], components: int = 4, fbo: bool = True) -> moderngl.Texture:
        if self.texture is None or self.texture.size != size or self.texture.components != components:
            self.release()
            self.key = None  # a new texture holds nothing yet
            self.texture = self.ctx.texture(size, components, alignment=1)
            self.texture.filter = (moderngl.LINEAR, moderngl.LINEAR)
            if fbo:
                self.fbo = self.ctx.framebuffer([self.texture])
        return self.texture

    @property
    def glo(self) -> int:
        return 0 if self.texture is None else int(self.texture.glo)

    def release(self) -> None:
        if self.fbo is not None:
            self.fbo.release()
            self.fbo = None
        if self.texture is not None:
            self.texture.release()
            self.texture = None


@dataclass(eq=False)
class StaticCache:
    """A layer holding a view's background with every object but the edited one drawn over it,
    its key, and the key it would have after the last full render (``pending``: the next edit
    of only that object builds it)."""

    layer: Layer
    pending: object = None
    image: object = None
    #: ``(static key, framebuffer)`` when that framebuffer holds this layer with only the
    #: movers of the last draw over it, inside ``drawn`` (their rectangles' union, or None)
    on: object = None
    drawn: tuple[int, int, int, int] | None = None


class Scene:
    """Owns the renderer, the uploaded meshes and the textures the panels show."""

    def __init__(self, ctx: moderngl.Context, session: Any) -> None:
        self.ctx = ctx
        self.session = session
        self.renderer = Renderer(session.camera, ctx)
        self.handles: dict[str, Any] = {}
        self.underlay = Layer(ctx)
        self.composite = Layer(ctx)
        self.focus = Layer(ctx)
        self.thumbs: dict[int, Layer] = {}
        self._bg = Layer(ctx)
        #: Backgrounds of the small views (focus view, depth strip, thumbnails) by size, apart
        #: from the composite's: sharing one texture reallocated it at every size change and
        #: made the composite upload its frame again on every edit
        self._small_bgs: OrderedDict[tuple[int, int], Layer] = OrderedDict()
        #: The composite's frame with every object but the moving one drawn over it, and the
        #: key it would have after the last full render (reused from the next render on).
        self._static = StaticCache(Layer(ctx))
        self._focus_static = StaticCache(Layer(ctx))
        self._rects: dict[object, tuple[int, int, int, int] | None] = {}
        self._rects_camera: object = None
        #: Whether edits of one object re-render only that object over the cached rest.
        self.cache_static = True
        self._scaled: tuple[object, U8] | None = None
        self._enhanced: OrderedDict[object, U8] = OrderedDict()
        self.timings: dict[str, float] = {}
        self.renders = 0
        #: Set when the viewport's composite was re-rendered during the current GUI frame: the
        #: focus view and the thumbnails then wait a frame, so a new frame shows at once.
        self.busy = False
        self._crop_cameras: dict[CropPlan, CameraModel] = {}
        #: Layers whose every pixel is opaque (the frame, and what draw_small and the
        #: composite render: alpha 1), which the window draws without blending
        self._opaque: weakref.WeakSet[Layer] = weakref.WeakSet((self.underlay, self.composite, self.focus, self._bg))
        #: The part of the composite texture that is shown (window pixels ``(x0, y0, x1, y1)``,
        #: image row 0 at the top; None: none); the frame (:attr:`frame_layer`) shows elsewhere.
        self.composite_region: Rect | None = None

    @property
    def frame_layer(self) -> Layer:
        """The composite's frame: the visible part of the frame at the composite's size and
        image rectangle (the composite's ``rect``), shown under :attr:`composite_region` of the composite. Drawing
        the objects only over their own region of the composite leaves the rest of it, most
        of the view, unpainted: one full-size pass less per new frame on a software
        rasterizer (7-10 ms at 944x790 on llvmpipe here, against 3-4 ms)."""
        return self._bg

    def displayed(self) -> U8:
        """What the viewport shows of the composite: an RGB ``(H, W, 3)`` image at the
        composite's size, row 0 at the top (the frame with the composite's region over it)."""
        bg, comp = self._bg.texture, self.composite.texture
        if bg is None or comp is None:
            raise RuntimeError("the composite has not been drawn")
        w, h = bg.size
        out = np.frombuffer(bg.read(alignment=1), np.uint8).reshape(h, w, 3)[:, :, ::-1].copy()
        if self.composite_region is not None:
            x0, y0, x1, y1 = self.composite_region
            rgba = np.frombuffer(comp.read(), np.uint8).reshape(h, w, 4)[::-1]
            out[y0:y1, x0:x1] = rgba[y0:y1, x0:x1, :3]
        return out

    def opaque_textures(self) -> set[int]:
        """GL names of the live textures that are opaque (see ``vispose/gui/backend.py``)."""
        return {layer.glo for layer in self._opaque if layer.texture is not None}

    def _use_screen(self) -> None:
        """Back to the window's framebuffer (imgui draws there); headless contexts have none."""
        if self.ctx.screen is not None:
            self.ctx.screen.use()

    # -- inputs ----------------------------------------------------------------------
    def handle(self, model: str) -> Any:
        h = self.handles.get(model)
        if h is None:
            h = self.handles[model] = self.renderer.upload(self.session.mesh(model))
        return h

    def render_objects(self, state: GuiState, frame_name: str) -> list[RenderObject]:
        """What the renderer draws for the current state (display settings, exclusions)."""
        if not state.view.show_models:
            return []
        project = self.session.project
        out = []
        for inst in project.sorted_instances():
            d = state.display_of(inst.id)
            if not d.visible:
                continue
            alpha = d.alpha * (0.35 if project.is_object_excluded(frame_name, inst.id) else 1.0)
            color = None if d.mode == "textured" else object_color(inst.id)
            world_T_obj = project.world_T_obj(inst.id, frame_name)
            if world_T_obj is None:  # mounted on a body with no pose in this frame: not drawn
                continue
            out.append(RenderObject(self.handle(inst.model), world_T_obj, inst.id, color, alpha, d.mode))
        return out

    def enhanced(self, key: object, image: U8, state: GuiState) -> U8:
        """The display copy of ``image`` (cached by frame key and enhancement settings)."""
        full_key = (key, image.shape, state.view.enhancement.key())
        out = self._enhanced.get(full_key)
        if out is None:
            out = self._enhanced[full_key] = enhance(image, state.view.enhancement)
            while len(self._enhanced) > 24:
                self._enhanced.popitem(last=False)
        self._enhanced.move_to_end(full_key)
        return out

    # -- underlay --------------------------------------------------------------------
    def update_underlay(self, key: object, image: U8, max_width: int | None = None) -> None:
        """Upload the (display) frame as the underlay texture, reduced to ``max_width``."""
        full_key = (key, image.shape, max_width)
        if self.underlay.key == full_key:
            return
        shown: np.ndarray = image
        if max_width is not None and image.shape[1] > max_width:
            s = max_width / image.shape[1]
            shown = shrink(image, (max_width, max(1, round(image.shape[0] * s))))
        t0 = time.perf_counter()
        tex = self.underlay.ensure((shown.shape[1], shown.shape[0]), 3, fbo=False)
        tex.swizzle = "BGR1"  # BGR bytes shown as RGB without a CPU conversion
        tex.write(np.ascontiguousarray(shown), alignment=1)  # no copy into bytes first
        self.underlay.key = full_key
        self.timings["underlay_ms"] = (time.perf_counter() - t0) * 1000

    # -- composite -------------------------------------------------------------------
    def _scaled_frame(self, key: object, image: U8, plan: CropPlan) -> U8:
        want = plan.scaled_size
        full_key = (key, image.shape, want)
        if self._scaled is None or self._scaled[0] != full_key:
            self._scaled = (full_key, shrink(image, want))  # the image itself at its own size
        return self._scaled[1]

    def update_composite(
        self,
        view: ViewTransform,
        world_T_cam: F64,
        objects: list[RenderObject],
        frame_key: object,
        image: U8,
        state_key: object,
        moving: int | None = None,
    ) -> bool:
        """Re-render the composite if anything it shows changed; True when it rendered.

        ``moving``: the id of the object being edited (the selection). While only it changes,
        the frame with every other object drawn over it is kept in a cached layer
        (:meth:`_static_layer`) and only the moving object is drawn over that, which gives the
        same pixels as drawing everything (tests/vispose/gui/test_gui_scene_cache.py); objects
        whose image rectangles overlap the moving one's are redrawn with it."""
        plan = plan_crop(view, self.session.camera)
        if plan is None:
            return False
        key = (plan, frame_key, image.shape, state_key)
        if self.composite.key == key:
            return False
        t0 = time.perf_counter()
        size = (plan.width, plan.height)
        bg = self._bg.ensure(size, 3, fbo=False)
        bg_key = ("composite", plan, frame_key, image.shape)
        if self._bg.key != bg_key:  # while dragging only the models change: keep the frame
            scaled = self._scaled_frame(frame_key, image, plan)
            crop = np.ascontiguousarray(scaled[plan.y0 : plan.y0 + plan.height, plan.x0 : plan.x0 + plan.width])
            bg.write(crop, alignment=1)
            self._bg.key = bg_key
        self.composite.ensure(size, 4)
        assert self.composite.fbo is not None
        self.renderer.set_camera(self._crop_camera(plan))
        region = union(*self._object_rects(world_T_cam, objects, size))
        paint = _pad(region, 3, size) or (0, 0, 0, 0)  # nothing in view: the frame alone shows
        bg.swizzle = "RGBA"  # the passes read the frame as uploaded (BGR); the window, as RGB
        fbo, cache = self.composite.fbo, self._static
        cached = self._draw_layer(fbo, cache, world_T_cam, objects, bg, bg_key, moving, size, paint)
        bg.swizzle = "BGR1"
        self._use_screen()
        nearest = view.zoom > 1.5
        assert self.composite.texture is not None
        for tex in (self.composite.texture, bg):
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST) if nearest else (moderngl.LINEAR, moderngl.LINEAR)
        self.composite.key = key
        self.composite.rect = plan.image_rect()  # the frame's too
        # shown: inside 1 px of what was painted (a linear sample there reads only painted pixels)
        self.composite_region = _pad(region, 2, size)
        self.renders += 1
        self.busy = True
        self.timings["composite_ms"] = (time.perf_counter() - t0) * 1000
        self.timings["composite_cached"] = float(cached)
        return True

    def _split_moving(
        self, world_T_cam: F64, objects: list[RenderObject], moving: int | None, size: tuple[int, int]
    ) -> tuple[list[RenderObject], list[RenderObject]] | None:
        """``(rest, movers)``: the moving object with every object whose image rectangle
        overlaps one of the movers' (repeatedly), and the rest, apart from all of them, which
        can be drawn once underneath: no pixel, depth test or outline of one group depends on
        the other (an outline tests only whether a neighbour's id differs from its own). None
        when nothing would stay cached."""
        if moving is None or not any(o.object_id == moving and o.visible for o in objects):
            return None
        rects = self._object_rects(world_T_cam, objects, size)
        mover = [o.object_id == moving for o in objects]
        changed = True
        while changed:
            changed = False
            for i, r in enumerate(rects):
                if mover[i] or r is None:
                    continue
                for j, q in enumerate(rects):
                    if mover[j] and q is not None and r[0] < q[2] and q[0] < r[2] and r[1] < q[3] and q[1] < r[3]:
                        mover[i] = changed = True
                        break
        if all(mover):
            return None
        return [o for o, m in zip(objects, mover) if not m], [o for o, m in zip(objects, mover) if m]

    def _object_rects(
        self, world_T_cam: F64, objects: list[RenderObject], size: tuple[int, int]
    ) -> list[tuple[int, int, int, int] | None]:
        """:meth:`Renderer.object_rects`, remembered per camera, frame pose and object pose
        (while one object moves, the others' are not recomputed)."""
        cam = self.renderer.camera
        if self._rects_camera is not cam or len(self._rects) > 256:
            self._rects_camera, self._rects = cam, {}
        base = (size, np.asarray(world_T_cam, dtype=np.float64).tobytes())
        keys = [(base, _objects_key([o])) for o in objects]
        missing = [i for i, k in enumerate(keys) if k not in self._rects]
        if missing:
            found = self.renderer.object_rects(world_T_cam, [objects[i] for i in missing], size)
            for i, r in zip(missing, found):
                self._rects[keys[i]] = r
        return [self._rects[k] for k in keys]

    def _draw_layer(
        self,
        fbo: moderngl.Framebuffer,
        cache: StaticCache,
        world_T_cam: F64,
        objects: list[RenderObject],
        bg: moderngl.Texture,
        bg_key: object,
        moving: int | None,
        size: tuple[int, int],
        paint: Rect | None = None,
    ) -> bool:
        """Draw ``objects`` over ``bg`` into ``fbo``; with a moving object apart from the rest,
        only it over ``cache``'s layer of the rest (rendered when the rest changes, and not on
        the first edit, which draws everything as usual). True when the cached layer was used.
        ``paint``: when everything is drawn, the background only inside this rectangle (what
        is shown of ``fbo``; None: everywhere); the cached path keeps ``fbo`` whole."""
        split = self._split_moving(world_T_cam, objects, moving, size) if self.cache_static else None
        drawn, under = objects, bg
        if split is not None:
            static, mover = split
            static_key = (bg_key, _objects_key(static))
            if cache.layer.key == static_key or cache.pending == static_key:
                tex = cache.layer.ensure(size, 4)
                tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
                if cache.layer.key != static_key:
                    # BGR, image row 0 at framebuffer row 0: a background like the frame's own
                    assert cache.layer.fbo is not None
                    self.renderer.draw_to_framebuffer(
                        cache.layer.fbo, world_T_cam, static, bg, (0, 0, *size), swap_rb=False, flip=False
                    )
                    cache.layer.key = static_key
                    self.timings["static_renders"] = self.timings.get("static_renders", 0.0) + 1.0
                drawn, under = mover, tex
            cache.pending = static_key  # the next change of only the mover reuses the rest
        else:
            cache.pending = None
        if drawn is objects:
            cache.on = None
            self.renderer.draw_to_framebuffer(fbo, world_T_cam, drawn, under, (0, 0, *size), background_rect=paint)
            return False
        # the framebuffer already shows the cached layer outside the last movers' rectangle:
        # only that is restored before the movers are drawn
        rect = union(*self._object_rects(world_T_cam, drawn, size))
        on = (cache.layer.key, fbo)
        region = cache.drawn if cache.on == on else (0, 0, *size)
        self.renderer.draw_to_framebuffer(
            fbo, world_T_cam, drawn, under, (0, 0, *size), background_rect=region or (0, 0, 0, 0)
        )
        cache.on, cache.drawn = on, rect
        return True

    def _crop_camera(self, plan: CropPlan) -> Any:
        """:func:`crop_camera` of a plan, cached (building a camera checks its distortion)."""
        cam = self._crop_cameras.get(plan)
        if cam is None:
            if len(self._crop_cameras) > 16:
                self._crop_cameras.clear()
            cam = crop_camera(self.session.camera, plan.scaled_size, plan.x0, plan.y0, plan.width, plan.height)
            self._crop_cameras[plan] = cam
        return cam

    # -- picking ---------------------------------------------------------------------
    def pick(
        self, view: ViewTransform, screen_xy: tuple[float, float], world_T_cam: F64, objects: list[RenderObject]
    ) -> int:
        """Object id under a viewport position (id buffer of the visible window, 0 = none)."""
        from vispose.gui.picking import pick_id

        plan = plan_crop(view, self.session.camera)
        if plan is None or not objects:
            return 0
        solid = [replace(o, mode="solid", alpha=1.0) for o in objects]
        self.renderer.set_camera(self._crop_camera(plan))
        ids, _ = self.renderer.render_ids(world_T_cam, solid)
        self._use_screen()
        uv = view.screen_to_image([screen_xy])[0]
        return pick_id(ids, plan.window_pixel(uv), radius=4)

    # -- small views -----------------------------------------------------------------
    def draw_small(
        self,
        layer: Layer,
        camera: CameraModel,
        world_T_cam: F64,
        objects: list[RenderObject],
        image: U8,
        key: object,
        moving: int | None = None,
    ) -> bool:
        """Render ``objects`` over ``image`` (already at ``camera``'s size) into ``layer``;
        for the focus view with ``moving`` as in :meth:`update_composite` (the same ``image``
        object for the same view keeps the rest cached)."""
        if layer.key == key:
            return False
        size = (camera.width, camera.height)
        bg = self._small_bg(size, image)
        layer.ensure(size, 4)
        self._opaque.add(layer)
        assert layer.fbo is not None
        self.renderer.set_camera(camera)
        if layer is self.focus and moving is not None:
            cache = self._focus_static
            cache.image = image  # held, so that its id names it while cached
            bg_key = ("small", id(image), size, camera)
            self._draw_layer(layer.fbo, cache, world_T_cam, objects, bg, bg_key, moving, size)
        else:
            self._focus_static.on = None  # whatever layer this is, it no longer shows a cached one
            self.renderer.draw_to_framebuffer(layer.fbo, world_T_cam, objects, bg, (0, 0, *size))
        self._use_screen()
        layer.key = key
        self.renders += 1
        return True

    def _small_bg(self, size: tuple[int, int], image: U8) -> moderngl.Texture:
        """The background texture of a small view of ``size`` holding ``image`` (uploaded
        unless it already holds that very array, as the focus view's while only models move)."""
        layer = self._small_bgs.get(size)
        if layer is None:
            layer = self._small_bgs[size] = Layer(self.ctx)
            while len(self._small_bgs) > 8:
                self._small_bgs.popitem(last=False)[1].release()
        self._small_bgs.move_to_end(size)
        tex = layer.ensure(size, 3, fbo=False)
        if layer.key is not image:  # the array itself is held as the key: its identity stays its own
            tex.write(np.ascontiguousarray(image).tobytes(), alignment=1)
            layer.key = image
        return tex

    def thumb(self, index: int) -> Layer:
        layer = self.thumbs.get(index)
        if layer is None:
            layer = self.thumbs[index] = Layer(self.ctx)
        return layer

    def drop_thumbs(self, keep: set[int]) -> None:
        for i in list(self.thumbs):
            if i not in keep:
                self.thumbs.pop(i).release()

    def release(self) -> None:
        for layer in (
            self.underlay,
            self.composite,
            self.focus,
            self._bg,
            self._static.layer,
            self._focus_static.layer,
            *self.thumbs.values(),
            *self._small_bgs.values(),
        ):
            layer.release()
        self.thumbs.clear()
        self._small_bgs.clear()
        self.renderer.release()


__all__ = ["CropPlan", "Layer", "Scene", "crop_camera", "display_scale", "plan_crop"]
