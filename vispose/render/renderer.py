"""The fisheye renderer: models drawn exactly through the camera model, headless or on screen.

Projection runs on the GPU (``shaders/camera.glsl``, the formulas of :mod:`vispose.camera`);
triangles are subdivided adaptively in tessellation shaders so that every edge that can
bound the image (silhouettes, occluding contours, mesh boundaries) stays within
``tolerance_px`` of the curved image of the straight edge, and edges inside the visible
surface within the attribute tolerance (docs/rendering.md). Geometry beyond
``camera.max_angle`` (or behind the camera) is discarded per fragment.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import moderngl
import numpy as np
import trimesh
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.render.bounds import Rect
from vispose.render.context import check_context, create_headless_context
from vispose.render.mesh import MeshHandle, upload_mesh
from vispose.render.objects import RenderObject, RenderResult
from vispose.render.passes import SceneSettings, SceneTargets, composite, draw_scene, object_rect
from vispose.render.readback import OutputPool, stats_in_rects
from vispose.render.stats import ObjectStats


class Renderer:
    """Draws :class:`RenderObject` lists through ``camera`` (Kannala-Brandt, pinhole-radtan,
    Double Sphere or EUCM) into offscreen buffers or a window.

    ``ctx`` is a moderngl context (e.g. a window's); None creates a headless EGL one.
    ``tolerance_px`` bounds how far rasterized edges may stray from their exact curved image
    (offscreen buffers); ``screen_tolerance_px`` the same for :meth:`draw_to_framebuffer`
    (display pixels, looser by default: invisible on screen and cheaper).
    """

    def __init__(
        self,
        camera: CameraModel,
        ctx: moderngl.Context | None = None,
        *,
        tolerance_px: float = 0.01,
        screen_tolerance_px: float = 0.1,
        near: float = 0.005,
        far: float = 1.0e4,
        outline_px: int = 1,
    ) -> None:
        self._owns_ctx = ctx is None  # a headless context made here is released with the renderer
        self.ctx = ctx if ctx is not None else create_headless_context()
        check_context(self.ctx)
        if outline_px not in (1, 2):
            raise VisposeError(f"outline_px must be 1 or 2, got {outline_px}", key="outline_px")
        if not 0 < near < far:
            raise VisposeError(f"need 0 < near < far, got near={near}, far={far}")
        if not (tolerance_px > 0 and screen_tolerance_px > 0):
            raise VisposeError("tolerances must be positive", key="tolerance_px")
        self.settings = SceneSettings(
            tolerance_px=float(tolerance_px), near=float(near), far=float(far), outline_px=outline_px
        )
        self.screen_settings = replace(self.settings, tolerance_px=float(screen_tolerance_px))
        self._targets: dict[tuple[int, int], SceneTargets] = {}
        self._background: moderngl.Texture | None = None
        self._scaled: dict[tuple[int, int], CameraModel] = {}
        self._camera: CameraModel
        self._outputs = OutputPool()
        self.set_camera(camera)

    # -- camera ------------------------------------------------------------------------------

    @property
    def camera(self) -> CameraModel:
        """The camera model frames are rendered with (its width x height is the image size)."""
        return self._camera

    def set_camera(self, camera: CameraModel) -> None:
        """Render with ``camera`` from now on (any size; buffers follow)."""
        self._camera = camera
        self._scaled.clear()

    def _camera_at(self, width: int, height: int) -> CameraModel:
        cam = self._scaled.get((width, height))
        if cam is None:
            cam = self._camera.resized(width, height)
            self._scaled[(width, height)] = cam
        return cam

    def _targets_for(self, size: tuple[int, int]) -> SceneTargets:
        t = self._targets.get(size)
        if t is None:
            if len(self._targets) >= 4:  # keep the GPU memory bounded when sizes keep changing
                for old in self._targets.values():
                    old.release()
                self._targets.clear()
            t = SceneTargets.create(self.ctx, size)
            self._targets[size] = t
        return t

    # -- meshes ------------------------------------------------------------------------------

    def upload(
        self,
        mesh: trimesh.Trimesh | trimesh.Scene,
        *,
        texture_filter: str = "linear",
        anisotropy: float = 8.0,
        max_edge: float | str | None = "auto",
    ) -> MeshHandle:
        """Upload a mesh once (object frame, metres) for use in any number of frames.

        ``texture_filter``: ``"linear"`` (trilinear, mipmapped; anisotropic up to
        ``anisotropy``, 1 = none) or ``"nearest"`` (crisp).
        ``max_edge``: edges longer than this (metres) are split at upload, conforming (no
        T-junctions); ``"auto"`` = min(0.25 m, diameter / 4); None: never. Short edges keep
        the GPU subdivision cheap (its cost grows with the square of a triangle's edge).
        """
        return upload_mesh(self.ctx, mesh, texture_filter=texture_filter, anisotropy=anisotropy, max_edge=max_edge)

    def background_texture(self, image_bgr: NDArray[np.uint8]) -> moderngl.Texture:
        """A texture holding a BGR uint8 image, for :meth:`draw_to_framebuffer`.

        Stored as 4 channels (B, G, R, 255), sampled bilinearly (mipmaps cost more than they
        give on software rasterizers). Update it with ``write_background``.
        """
        img = _check_image(image_bgr)
        tex = self.ctx.texture((img.shape[1], img.shape[0]), 4, _bgra(img).tobytes())
        tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
        return tex

    # -- offscreen rendering -----------------------------------------------------------------

    def render(
        self,
        world_T_cam: NDArray[np.float64],
        objects: Sequence[RenderObject],
        background: NDArray[np.uint8] | None = None,
        *,
        lighting: bool = True,
    ) -> RenderResult:
        """Colour overlay, id buffer and distance buffer of one frame at the camera's size.

        ``background`` (H, W, 3) BGR uint8 of the camera's size, or None (black).
        """
        cam = self._camera
        size = (cam.width, cam.height)
        bg_tex = None
        if background is not None:
            img = _check_image(background)
            if img.shape[:2] != (cam.height, cam.width):
                raise VisposeError(
                    f"background is {img.shape[1]}x{img.shape[0]} but the camera is {cam.width}x{cam.height}",
                    hint="resize the image or use camera.scaled()",
                )
            bg_tex = self._background_for(img)
        targets = self._targets_for(size)
        rect = draw_scene(
            self.ctx, targets, cam, _pose(world_T_cam), objects, self.settings, color_pass=True, lighting=lighting
        )
        color = self._outputs.take((cam.height, cam.width, 3), np.uint8, None)
        if bg_tex is None and all(_opaque(o) for o in objects):
            # over black with opaque solid objects the composite is the scene colour itself
            # (mix(0, c, 1) = c, black where nothing is drawn): read it directly
            targets.fbo_color.read_into(color, components=3, attachment=2, alignment=1)
        else:
            composite(
                self.ctx, targets, targets.fbo_output, (0, 0, *size), bg_tex, self.settings, flip=False, swap_rb=False
            )
            targets.fbo_output.read_into(color, components=3, alignment=1)
        outlined = any(o.visible and o.mode == "outline" for o in objects)
        ids, distance = self._read_ids(targets, rect, absolute=outlined)
        return RenderResult(color=color, ids=ids, distance=distance, region=rect)

    def render_ids(
        self, world_T_cam: NDArray[np.float64], objects: Sequence[RenderObject]
    ) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
        """Id buffer (H, W) int32 and distance buffer (H, W) float32 metres; no colour pass."""
        ids, distance, _ = self._render_ids(world_T_cam, objects)
        return ids, distance

    def _render_ids(
        self, world_T_cam: NDArray[np.float64], objects: Sequence[RenderObject]
    ) -> tuple[NDArray[np.int32], NDArray[np.float32], Rect | None]:
        cam = self._camera
        targets = self._targets_for((cam.width, cam.height))
        rect = draw_scene(self.ctx, targets, cam, _pose(world_T_cam), objects, self.settings, color_pass=False)
        ids, distance = self._read_ids(targets, rect)
        return ids, distance, rect

    def render_stats(
        self, world_T_cam: NDArray[np.float64], objects: Sequence[RenderObject]
    ) -> tuple[NDArray[np.int32], NDArray[np.float32], dict[int, ObjectStats]]:
        """:meth:`render_ids` plus each object's visible pixel count and box (the fast export path:
        only the part of the image the objects can reach is read back and scanned)."""
        ids, distance, _ = self._render_ids(world_T_cam, objects)
        targets = self._targets_for((self._camera.width, self._camera.height))
        return ids, distance, stats_in_rects(ids, targets.rects, targets.rect_ids)

    def amodal_masks(
        self, world_T_cam: NDArray[np.float64], objects: Sequence[RenderObject]
    ) -> dict[int, NDArray[np.bool_]]:
        """Each visible object's full silhouette as if alone: object_id -> (H, W) bool."""
        out: dict[int, NDArray[np.bool_]] = {}
        for obj in objects:
            if obj.visible:
                ids, _ = self.render_ids(world_T_cam, [obj])
                out[obj.object_id] = ids != 0
        return out

    def _read_ids(
        self, targets: SceneTargets, rect: Rect | None, absolute: bool = False
    ) -> tuple[NDArray[np.int32], NDArray[np.float32]]:
        """Full-size id and distance arrays; only the objects' rectangles are read from the GPU
        (each, or their union ``rect`` when that is smaller); the rest is clear."""
        w, h = targets.size
        rects: Sequence[Rect] = targets.rects
        if rect is not None:
            area = sum((r[2] - r[0]) * (r[3] - r[1]) for r in rects)
            if not rects or area >= (rect[2] - rect[0]) * (rect[3] - rect[1]):
                rects = [rect]
        whole = rect is not None and list(rects) == [(0, 0, w, h)]  # all read back: no clearing
        ids = self._outputs.take((h, w), np.int32, None if whole else 0)
        distance = self._outputs.take((h, w), np.float32, None if whole else np.inf)
        if rect is None:
            return ids, distance
        if whole:  # straight into the outputs (no full-size temporaries)
            targets.fbo_ids.read_into(ids, viewport=(0, 0, w, h), components=1, attachment=0, dtype="i4")
            targets.fbo_ids.read_into(distance, viewport=(0, 0, w, h), components=1, attachment=1, dtype="f4")
            if absolute:
                np.abs(ids, out=ids)
            return ids, distance
        for x0, y0, x1, y1 in rects:
            vp = (x0, y0, x1 - x0, y1 - y0)
            sub_ids = np.empty((y1 - y0, x1 - x0), dtype=np.int32)
            sub_dist = np.empty((y1 - y0, x1 - x0), dtype=np.float32)
            targets.fbo_ids.read_into(sub_ids, viewport=vp, components=1, attachment=0, dtype="i4")
            targets.fbo_ids.read_into(sub_dist, viewport=vp, components=1, attachment=1, dtype="f4")
            if absolute:  # colour passes negate the ids of outline-mode objects
                np.abs(sub_ids, out=sub_ids)
            ids[y0:y1, x0:x1] = sub_ids
            distance[y0:y1, x0:x1] = sub_dist
        return ids, distance

    def _background_for(self, img: NDArray[np.uint8]) -> moderngl.Texture:
        size = (img.shape[1], img.shape[0])
        tex = self._background
        if tex is None or tex.size != size:
            if tex is not None:
                tex.release()
            tex = self.ctx.texture(size, 3, alignment=1)
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
            self._background = tex
        tex.write(img.tobytes(), alignment=1)
        return tex

    # -- on screen ---------------------------------------------------------------------------

    def draw_to_framebuffer(
        self,
        fbo: moderngl.Framebuffer,
        world_T_cam: NDArray[np.float64],
        objects: Sequence[RenderObject],
        background_texture: moderngl.Texture | None = None,
        viewport: tuple[int, int, int, int] | None = None,
        *,
        lighting: bool = True,
        swap_rb: bool = True,
        flip: bool = True,
        background_rect: Rect | None = None,
    ) -> None:
        """Draw the overlay into ``fbo`` (e.g. ``ctx.screen``) at ``viewport`` (x, y, w, h).

        The camera is scaled to the viewport; image row 0 is at the top of the viewport
        (``flip=False``: at its bottom, i.e. framebuffer row 0, the orientation of textures
        written from images, so that the result can serve as another draw's background).
        ``background_texture`` holds BGR bytes (see :meth:`background_texture`), any size.
        ``swap_rb`` writes RGB (what windows show); False writes BGR. ``background_rect``
        (x0, y0, x1, y1) in image pixels of the viewport: draw the background only there, the
        ``fbo`` holding it everywhere else already (e.g. from this draw's previous frame).
        """
        vp = tuple(int(v) for v in (viewport if viewport is not None else fbo.viewport))
        if len(vp) != 4 or vp[2] <= 0 or vp[3] <= 0:
            raise VisposeError(f"viewport must be (x, y, width, height) with a positive size, got {vp}")
        x, y, w, h = vp
        targets = self._targets_for((w, h))
        draw_scene(
            self.ctx,
            targets,
            self._camera_at(w, h),
            _pose(world_T_cam),
            objects,
            self.screen_settings,
            color_pass=True,
            lighting=lighting,
        )
        composite(
            self.ctx,
            targets,
            fbo,
            (x, y, w, h),
            background_texture,
            self.screen_settings,
            flip=flip,
            swap_rb=swap_rb,
            background_rect=background_rect,
        )

    def object_rects(
        self, world_T_cam: NDArray[np.float64], objects: Sequence[RenderObject], size: tuple[int, int]
    ) -> list[Rect | None]:
        """Per object, the pixel rectangle ``(x0, y0, x1, y1)`` (exclusive ends) of a
        ``size`` image (the camera scaled to it, as :meth:`draw_to_framebuffer` does) outside
        which it draws nothing, or None when it cannot show (hidden or out of view)."""
        cam = self._camera_at(int(size[0]), int(size[1]))
        cam_T_world = np.linalg.inv(_pose(world_T_cam))
        return [object_rect(cam, cam_T_world @ o.world_T_obj, o) if o.visible else None for o in objects]

    def release(self) -> None:
        """Free this renderer's buffers (meshes are released by their handles). A headless
        context the renderer created itself is released too, with every mesh uploaded to it."""
        for t in self._targets.values():
            t.release()
        self._targets.clear()
        self._outputs.clear()
        if self._background is not None:
            self._background.release()
            self._background = None
        if self._owns_ctx:
            self._owns_ctx = False
            self.ctx.release()


def _opaque(obj: RenderObject) -> bool:
    """Whether ``obj`` composites as its plain scene colour (no transparency, no outline)."""
    return not obj.visible or (obj.mode in ("solid", "textured") and float(obj.alpha) >= 1.0)


def _pose(world_T_cam: NDArray[np.float64]) -> NDArray[np.float64]:
    m = np.asarray(world_T_cam, dtype=np.float64)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise VisposeError(f"world_T_cam must be a finite 4x4 matrix, got shape {m.shape}", key="world_T_cam")
    return m


def _bgra(img: NDArray[np.uint8]) -> NDArray[np.uint8]:
    out = np.empty((img.shape[0], img.shape[1], 4), dtype=np.uint8)
    out[:, :, :3] = img
    out[:, :, 3] = 255
    return out


def write_background(texture: moderngl.Texture, image_bgr: NDArray[np.uint8]) -> None:
    """Replace the image of a texture made by :meth:`Renderer.background_texture` (same size)."""
    img = _check_image(image_bgr)
    if (img.shape[1], img.shape[0]) != texture.size:
        raise VisposeError(f"image is {img.shape[1]}x{img.shape[0]}, the texture {texture.size[0]}x{texture.size[1]}")
    texture.write(_bgra(img).tobytes())


def _check_image(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise VisposeError(f"expected a BGR uint8 image (H, W, 3), got {img.dtype} {img.shape}")
    return np.ascontiguousarray(img)
