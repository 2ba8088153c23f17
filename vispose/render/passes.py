"""Render targets and the two GPU passes: the scene pass (ids, distance, colour) and the
composite pass (colour over the background, silhouette outlines)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import moderngl
import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.render.bounds import Rect, sphere_rect, union
from vispose.render.context import program, set_uniforms
from vispose.render.gl_camera import camera_define, camera_uniforms, is_linear, pixels_per_radian, tess_step
from vispose.render.mesh import COLOR_FLAT, COLOR_TEXTURE
from vispose.render.objects import MODE_CODES, RenderObject
from vispose.render.split import draw_ranges, levels_bound, needs_split


@dataclass(eq=False)
class SceneTargets:
    """Offscreen attachments of one size: ids (R32I; negative for outline-mode objects in
    colour passes), distance (R32F), colour (RGBA8), depth; and the composite output (RGBA8)."""

    size: tuple[int, int]
    ids: moderngl.Texture
    distance: moderngl.Texture
    color: moderngl.Texture
    depth: moderngl.Texture
    output: moderngl.Texture
    fbo_color: moderngl.Framebuffer
    fbo_ids: moderngl.Framebuffer
    fbo_output: moderngl.Framebuffer
    clear_ids: moderngl.Framebuffer
    clear_distance: moderngl.Framebuffer
    clear_color: moderngl.Framebuffer
    # Outside these rectangles every attachment holds its clear value (ids / distance /
    # depth, and colour), so a frame clears only what the previous one drew.
    dirty: Rect | None = None
    dirty_color: Rect | None = None
    rects: tuple[Rect, ...] = ()  # the objects' rectangles of the last pass
    rect_ids: tuple[int, ...] = ()  # and their object ids

    @classmethod
    def create(cls, ctx: moderngl.Context, size: tuple[int, int]) -> SceneTargets:
        ids = ctx.texture(size, 1, dtype="i4")
        distance = ctx.texture(size, 1, dtype="f4")
        color = ctx.texture(size, 4, dtype="f1")
        depth = ctx.depth_texture(size)
        output = ctx.texture(size, 4, dtype="f1")
        for t in (ids, distance):
            t.filter = (moderngl.NEAREST, moderngl.NEAREST)
        color.filter = (moderngl.NEAREST, moderngl.NEAREST)
        targets = cls(
            size=size,
            ids=ids,
            distance=distance,
            color=color,
            depth=depth,
            output=output,
            fbo_color=ctx.framebuffer(color_attachments=[ids, distance, color], depth_attachment=depth),
            fbo_ids=ctx.framebuffer(color_attachments=[ids, distance], depth_attachment=depth),
            fbo_output=ctx.framebuffer(color_attachments=[output]),
            clear_ids=ctx.framebuffer(color_attachments=[ids]),
            clear_distance=ctx.framebuffer(color_attachments=[distance], depth_attachment=depth),
            clear_color=ctx.framebuffer(color_attachments=[color]),
        )
        full = (0, 0, *size)
        targets.dirty = targets.dirty_color = full
        targets.clear(True)
        return targets

    def clear(self, with_color: bool) -> None:
        """Reset the dirty rectangles to the clear values."""
        if self.dirty is not None:
            vp = _viewport(self.dirty)
            self.clear_ids.clear(0.0, 0.0, 0.0, 0.0, viewport=vp)
            self.clear_distance.clear(math.inf, 0.0, 0.0, 0.0, depth=1.0, viewport=vp)
            self.dirty = None
        if with_color and self.dirty_color is not None:
            self.clear_color.clear(0.0, 0.0, 0.0, 0.0, viewport=_viewport(self.dirty_color))
            self.dirty_color = None

    def release(self) -> None:
        for obj in (
            self.fbo_color,
            self.fbo_ids,
            self.fbo_output,
            self.clear_ids,
            self.clear_distance,
            self.clear_color,
            self.ids,
            self.distance,
            self.color,
            self.depth,
            self.output,
        ):
            obj.release()


def _viewport(rect: Rect) -> tuple[int, int, int, int]:
    return (rect[0], rect[1], rect[2] - rect[0], rect[3] - rect[1])


def _mat4(m: NDArray[np.float64]) -> tuple[float, ...]:
    return tuple(np.asarray(m, dtype=np.float32).T.ravel().tolist())


def _mat3(m: NDArray[np.float64]) -> tuple[float, ...]:
    return tuple(np.asarray(m, dtype=np.float32).T.ravel().tolist())


@dataclass(frozen=True)
class SceneSettings:
    """Pass-wide settings: subdivision tolerances (px: the edge's bend across its chord; the
    uneven spacing along it, which only shifts interpolated attributes; a coarse one setting
    the largest angle per piece), near / far (m), line widths (px).

    ``inner_ratio``: edges inside the visible surface bend at most this fraction of the
    thinner neighbouring face's image thickness (0: every edge held to ``tolerance_px``, the
    slower reference the tests and the benchmark compare with); ``grazing_cos``: faces seen
    at a smaller |cos| of the view angle count as edge-on (their edges stay exact).
    See ``shaders/mesh.tesc.glsl``."""

    tolerance_px: float = 0.01
    angle_tolerance_px: float = 0.25
    along_tolerance_px: float = 0.25
    inner_ratio: float = 0.25
    grazing_cos: float = 0.1
    near: float = 0.005
    far: float = 1.0e4
    outline_px: int = 1
    wire_width_px: float = 1.0


def mesh_program(ctx: moderngl.Context, camera: CameraModel, color_pass: bool) -> moderngl.Program:
    """The scene program for ``camera``'s model (ids + distance, or with COLOR_PASS colour too):
    subdivided in tessellation shaders, or for a linear camera (:func:`is_linear`) not."""
    if is_linear(camera):
        return program(
            ctx,
            "mesh_linear.vert.glsl",
            "mesh.frag.glsl",
            defines=(camera_define(camera), "LINEAR_CAMERA", *(("COLOR_PASS",) if color_pass else ())),
        )
    return program(
        ctx,
        "mesh.vert.glsl",
        "mesh.frag.glsl",
        tess_control="mesh.tesc.glsl",
        tess_evaluation="mesh.tese.glsl",
        defines=(camera_define(camera), *(("COLOR_PASS",) if color_pass else ())),
    )


def draw_scene(
    ctx: moderngl.Context,
    targets: SceneTargets,
    camera: CameraModel,
    world_T_cam: NDArray[np.float64],
    objects: Sequence[RenderObject],
    settings: SceneSettings,
    *,
    color_pass: bool,
    lighting: bool = True,
) -> Rect | None:
    """Rasterize ``objects`` through ``camera`` into ``targets`` (image row 0 = framebuffer row 0).

    Returns the rectangle holding every pixel drawn (None: nothing can show).
    """
    prog = mesh_program(ctx, camera, color_pass)
    fbo = targets.fbo_color if color_pass else targets.fbo_ids
    targets.clear(color_pass)
    fbo.use()
    fbo.viewport = (0, 0, *targets.size)
    ctx.enable(moderngl.DEPTH_TEST)
    ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
    ctx.depth_func = "<"
    ctx.patch_vertices = 3
    uniforms = _scene_uniforms(camera, targets, settings, lighting)
    set_uniforms(prog, uniforms)
    cam_T_world = np.linalg.inv(np.asarray(world_T_cam, dtype=np.float64))
    linear = is_linear(camera)
    split = needs_split(ctx.info) and not linear
    f_eff = pixels_per_radian(camera)
    drawn: Rect | None = None
    rects: list[Rect] = []
    rect_ids: list[int] = []
    for obj in objects:
        if not obj.visible:
            continue
        cam_T_obj = cam_T_world @ obj.world_T_obj
        rect = object_rect(camera, cam_T_obj, obj)
        if rect is None:
            continue
        drawn = union(drawn, rect)
        rects.append(rect)
        rect_ids.append(obj.object_id)
        normal_m = np.asarray(np.linalg.inv(cam_T_obj[:3, :3]).T, dtype=np.float64)
        set_uniforms(
            prog, {"u_cam_T_obj": _mat4(cam_T_obj), "u_cam_R_obj": _mat3(normal_m), "u_object_id": obj.object_id}
        )
        mirror = float(np.sign(np.linalg.det(cam_T_obj[:3, :3])))
        for part in obj.mesh.parts:
            set_uniforms(prog, {"u_cull_back": mirror if part.closed else 0.0})
            if color_pass:
                _use_part_colour(prog, part, obj)
            vao = part.vao(ctx, prog)
            if linear:
                _draw_linear(ctx, vao, mirror if part.closed else 0.0)
            elif split:
                for first, count in _part_ranges(part, cam_T_obj, camera, f_eff, uniforms["u_tess_step"], settings):
                    vao.render(moderngl.PATCHES, vertices=3 * count, first=3 * first)
            else:
                vao.render(moderngl.PATCHES)
    ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
    targets.dirty = drawn
    targets.rects = tuple(rects)
    targets.rect_ids = tuple(rect_ids)
    if color_pass:
        targets.dirty_color = drawn
    return drawn


def _draw_linear(ctx: moderngl.Context, vao: moderngl.VertexArray, cull_back: float) -> None:
    """Draw a part's triangles without subdivision, back faces of a closed mesh culled as the
    subdivided path culls them (``cull_back``: +1, or -1 for a mirroring pose; 0 keeps all). A
    face the camera sees from its front winds clockwise in the window: pixels run right and
    down while normalized device coordinates run right and up."""
    if cull_back == 0.0:
        ctx.disable(moderngl.CULL_FACE)
    else:
        ctx.enable(moderngl.CULL_FACE)
        ctx.front_face = "cw" if cull_back > 0 else "ccw"
        ctx.cull_face = "back"
    vao.render(moderngl.TRIANGLES)


def _scene_uniforms(camera: Any, targets: SceneTargets, settings: SceneSettings, lighting: bool) -> dict[str, Any]:
    """The uniforms every object of a scene pass shares: camera model, tessellation, depth, lighting."""
    uniforms: dict[str, Any] = camera_uniforms(camera)
    uniforms.update(
        u_size_px=(float(targets.size[0]), float(targets.size[1])),
        u_tess_step=tess_step(camera, settings.angle_tolerance_px),
        u_tess_tolerance_px=settings.tolerance_px,
        u_tess_along_px=settings.along_tolerance_px,
        u_tess_inner_ratio=settings.inner_ratio,
        u_tess_grazing=settings.grazing_cos,
        u_near=settings.near,
        u_far=settings.far,
        u_log_depth_scale=1.0 / math.log(settings.far / settings.near),
        u_lighting=bool(lighting),
        u_wire_width=settings.wire_width_px,
        u_texture=0,
    )
    return uniforms


def _use_part_colour(prog: moderngl.Program, part: Any, obj: RenderObject) -> None:
    """Colour uniforms (and texture unit 0) of one mesh part: the object's flat colour if it has one."""
    source = part.color_source
    color = part.base_color
    if obj.color is not None:
        source, color = COLOR_FLAT, obj.color
    if source == COLOR_TEXTURE and part.texture is not None:
        part.texture.use(0)
    set_uniforms(
        prog,
        {
            "u_color_source": source,
            "u_color": tuple(float(c) for c in color),
            "u_alpha": float(obj.alpha),
            "u_mode": MODE_CODES[obj.mode],
        },
    )


def _part_ranges(
    part: Any, cam_T_obj: NDArray[np.float64], camera: CameraModel, f_eff: float, step: float, settings: SceneSettings
) -> list[tuple[int, int]]:
    """Draw ranges of a part for software rasterizers: blocks out of view are skipped, the rest
    grouped under the generated-vertex budget (vispose/render/split.py)."""
    assert part.block_centres is not None and part.block_radii is not None
    assert part.block_max_edge is not None and part.block_faces is not None
    scale = float(np.max(np.linalg.norm(cam_T_obj[:3, :3], axis=0)))
    centres = part.block_centres @ cam_T_obj[:3, :3].T + cam_T_obj[:3, 3]
    radii = part.block_radii * scale
    dist = np.linalg.norm(centres, axis=1)
    # a block's sphere wholly beyond max_angle (or behind a narrow camera) cannot show
    cos_t = np.clip(centres[:, 2] / np.maximum(dist, 1e-12), -1.0, 1.0)
    alpha = np.arcsin(np.clip(radii / np.maximum(dist, 1e-12), 0.0, 1.0))
    visible = (dist <= radii) | (np.arccos(cos_t) - alpha <= camera.max_angle)
    levels = levels_bound(part.block_max_edge * scale, dist - radii, f_eff, step, settings.tolerance_px)
    return draw_ranges(part.block_faces, levels, visible)


def object_rect(camera: CameraModel, cam_T_obj: NDArray[np.float64], obj: RenderObject) -> Rect | None:
    """Image rectangle of the object's bounding sphere (None: out of view)."""
    lo, hi = obj.mesh.bounds
    centre = cam_T_obj[:3, :3] @ (0.5 * (lo + hi)) + cam_T_obj[:3, 3]
    scale = float(np.max(np.linalg.norm(cam_T_obj[:3, :3], axis=0)))
    radius = 0.5 * float(np.linalg.norm(hi - lo)) * scale
    return sphere_rect(camera, centre, radius)


def composite(
    ctx: moderngl.Context,
    targets: SceneTargets,
    fbo: moderngl.Framebuffer,
    viewport: tuple[int, int, int, int],
    background: moderngl.Texture | None,
    settings: SceneSettings,
    *,
    flip: bool,
    swap_rb: bool,
    background_rect: Rect | None = None,
) -> None:
    """Colour over ``background`` (or black) into ``fbo`` at ``viewport``.

    ``background_rect``: draw the background only inside this image rectangle (the caller's
    ``fbo`` already holds it everywhere else, e.g. the same draw's previous frame)."""
    fbo.use()
    fbo.viewport = viewport
    ctx.disable(moderngl.DEPTH_TEST | moderngl.BLEND)
    if background is not None:
        background.use(0)
    x, y, w, h = viewport
    defines = tuple(
        d for d, on in (("HAS_BACKGROUND", background is not None), ("FLIP", flip), ("SWAP_RB", swap_rb)) if on
    )
    # the background everywhere (a plain textured quad, or a clear), then the scene inside
    # each object's rectangle
    if background is not None:
        bg_defines = tuple(d for d, on in (("FLIP", flip), ("SWAP_RB", swap_rb)) if on)
        bg_prog = program(ctx, "background.vert.glsl", "background.frag.glsl", defines=bg_defines)
        set_uniforms(bg_prog, {"u_background": 0})
        if background_rect is None:
            _fullscreen_vao(ctx, bg_prog).render(moderngl.TRIANGLE_STRIP, vertices=4)
        else:
            bx0, by0 = max(0, background_rect[0]), max(0, background_rect[1])
            bx1, by1 = min(w, background_rect[2]), min(h, background_rect[3])
            if bx1 > bx0 and by1 > by0:
                fbo.scissor = (x + bx0, y + (h - by1 if flip else by0), bx1 - bx0, by1 - by0)
                _fullscreen_vao(ctx, bg_prog).render(moderngl.TRIANGLE_STRIP, vertices=4)
                fbo.scissor = None  # type: ignore[assignment]
    else:  # black, leaving the target's depth buffer as it is
        depth_mask = fbo.depth_mask
        fbo.depth_mask = False
        fbo.clear(0.0, 0.0, 0.0, 1.0, viewport=viewport)
        fbo.depth_mask = depth_mask
    if not targets.rects:
        return
    prog = program(
        ctx, "fullscreen.vert.glsl", "composite.frag.glsl", defines=(*defines, f"OUTLINE_PX {int(settings.outline_px)}")
    )
    targets.color.use(1)
    targets.ids.use(2)
    set_uniforms(
        prog, {"u_background": 0, "u_color": 1, "u_ids": 2, "u_origin": (float(x), float(y)), "u_size": targets.size}
    )
    vao = _fullscreen_vao(ctx, prog)
    for x0, y0, x1, y1 in _composite_rects(targets.rects):
        wy = y + (h - y1 if flip else y0)
        fbo.scissor = (x + x0, wy, x1 - x0, y1 - y0)
        vao.render(moderngl.TRIANGLES, vertices=3)
    fbo.scissor = None  # type: ignore[assignment]


def _composite_rects(rects: Sequence[Rect]) -> Sequence[Rect]:
    """The rectangles the composite step shades: the objects' own, or their union when they
    overlap so much that the union is smaller than their summed area (a pixel shaded twice
    gives the same value, so this only saves work; e.g. a terrain drawn as many tiles)."""
    if len(rects) < 2:
        return rects
    area = sum((r[2] - r[0]) * (r[3] - r[1]) for r in rects)
    whole = union(*rects)
    assert whole is not None
    return [whole] if area >= (whole[2] - whole[0]) * (whole[3] - whole[1]) else rects


_VAOS: dict[tuple[int, int], moderngl.VertexArray] = {}


def _fullscreen_vao(ctx: moderngl.Context, prog: moderngl.Program) -> moderngl.VertexArray:
    key = (id(ctx), id(prog))
    vao = _VAOS.get(key)
    if vao is None or vao.ctx is not ctx or vao.program is not prog:
        vao = ctx.vertex_array(prog, [])
        _VAOS[key] = vao
    return vao
