"""Mesh upload: trimesh geometry to GPU buffers, textures and (when needed) subdivision.

A :class:`MeshHandle` is made once per model by :meth:`Renderer.upload` and drawn in any
number of frames. The exact fisheye rasterization itself subdivides on the GPU (tessellation,
see ``shaders/mesh.tesc.glsl``), up to 64 pieces per edge; meshes with edges longer than
``max_edge`` metres are first split here so that this limit is never reached at the working
distances (terrain meshes seen from a few centimetres).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import moderngl
import numpy as np
import trimesh
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.render.split import BLOCK_FACES
from vispose.render.subdivide import split_long_edges

#: Longest edge (metres) left after upload-time splitting for large meshes ...
DEFAULT_MAX_EDGE = 0.25
#: ... and, as a fraction of the mesh's diameter, for small ones (handles: about 3-6 cm).
MAX_EDGE_FRACTION = 1.0 / 4.0
#: Upper bound on triangles produced by upload-time subdivision.
MAX_SUBDIVIDED_FACES = 4_000_000
TEXTURE_FILTERS = ("linear", "nearest")

# vertex layout: position 3f, normal 3f, uv 2f, colour 4f (b, g, r, a), original-edge bits 1f,
# across-edge neighbour 4f. Triangles are stored unindexed (three vertices per face) so that
# each face's vertices carry its edge bits (bit i: edge v_i -> v_i+1 is an edge of the mesh as
# loaded, not an upload split) and, for edge v_i -> v_i+1, the corner of the neighbouring face
# opposite that edge (xyz; w = 1, or 0 where the edge has no single consistently wound
# neighbour). The tessellation control shader uses the neighbour to tell silhouette edges
# (exact subdivision) from edges inside the visible surface (attributes only).
VERTEX_FORMAT = "3f 3f 2f 4f 1f 4f"
VERTEX_ATTRIBUTES = ("in_position", "in_normal", "in_uv", "in_color", "in_edges", "in_opposite")

COLOR_FLAT, COLOR_TEXTURE, COLOR_VERTEX = 0, 1, 2


@dataclass(eq=False)
class MeshPart:
    """One uploaded geometry with a single material."""

    vbo: moderngl.Buffer  # unindexed: vertices 3f .. 3f + 2 form face f
    n_faces: int
    color_source: int  # COLOR_FLAT, COLOR_TEXTURE or COLOR_VERTEX
    base_color: tuple[float, float, float]  # b, g, r in 0..1 (the material's diffuse colour)
    texture: moderngl.Texture | None = None
    closed: bool = False  # watertight with outward, consistent winding: back faces never show
    # blocks of BLOCK_FACES consecutive faces: bounding-sphere centres (B, 3), radii (B,),
    # longest edges (B,) and face counts (B,), for culling and draw splitting per block
    block_centres: NDArray[np.float64] | None = None
    block_radii: NDArray[np.float64] | None = None
    block_max_edge: NDArray[np.float64] | None = None
    block_faces: NDArray[np.int64] | None = None
    vaos: dict[int, moderngl.VertexArray] = field(default_factory=dict)

    def vao(self, ctx: moderngl.Context, prog: moderngl.Program) -> moderngl.VertexArray:
        """The vertex array binding this part's buffers to ``prog`` (made once per program)."""
        vao = self.vaos.get(id(prog))
        if vao is None:
            names = [a for a in VERTEX_ATTRIBUTES if a in prog]
            fmt = " ".join(
                f if a in names else f"{int(f[:-1]) * 4}x" for f, a in zip(VERTEX_FORMAT.split(), VERTEX_ATTRIBUTES)
            )
            vao = ctx.vertex_array(prog, [(self.vbo, fmt, *names)])
            self.vaos[id(prog)] = vao
        return vao

    def release(self) -> None:
        for vao in self.vaos.values():
            vao.release()
        self.vaos.clear()
        self.vbo.release()

        if self.texture is not None:
            self.texture.release()


@dataclass(eq=False)
class MeshHandle:
    """A mesh uploaded to one context: parts (one per material), object-frame bounds (2, 3)."""

    parts: list[MeshPart]
    bounds: NDArray[np.float64]
    n_faces: int
    n_vertices: int

    def release(self) -> None:
        """Free the GPU buffers and textures."""
        for part in self.parts:
            part.release()
        self.parts = []


def _material_image_and_colour(visual: Any) -> tuple[Any, tuple[float, float, float]]:
    """(PIL image or None, diffuse b, g, r) of a trimesh TextureVisuals' material."""
    mat = getattr(visual, "material", None)
    image = None
    rgba = np.array([204, 204, 204, 255], dtype=np.float64)
    if mat is not None:
        image = getattr(mat, "image", None)
        if image is None:
            image = getattr(mat, "baseColorTexture", None)
        diffuse = getattr(mat, "diffuse", None)
        if diffuse is None:
            diffuse = getattr(mat, "baseColorFactor", None)
        if diffuse is not None:
            d = np.asarray(diffuse, dtype=np.float64).ravel()
            if d.size >= 3:
                rgba[: d.size] = d[:4] if d.max() > 1.0 else d[:4] * 255.0
    return image, (rgba[2] / 255.0, rgba[1] / 255.0, rgba[0] / 255.0)


def _image_to_bgr(image: Any) -> NDArray[np.uint8]:
    arr = np.asarray(image.convert("RGB"), dtype=np.uint8)
    return np.ascontiguousarray(arr[:, :, ::-1])


def _blocks(tri: NDArray[np.float64]) -> dict[str, NDArray[Any]]:
    """Per-block bounds of triangles ``tri`` (F, 3, 3), blocks of BLOCK_FACES consecutive faces."""
    n = len(tri)
    starts = np.arange(0, n, BLOCK_FACES)
    counts = np.minimum(BLOCK_FACES, n - starts)
    lo = np.minimum.reduceat(tri.min(axis=1), starts, axis=0)
    hi = np.maximum.reduceat(tri.max(axis=1), starts, axis=0)
    edges = np.max(np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2), axis=1)
    return {
        "block_centres": 0.5 * (lo + hi),
        "block_radii": 0.5 * np.linalg.norm(hi - lo, axis=1),
        "block_max_edge": np.maximum.reduceat(edges, starts),
        "block_faces": counts.astype(np.int64),
    }


def neighbour_corners(vertices: NDArray[np.float64], faces: NDArray[np.int64]) -> NDArray[np.float64]:
    """For each face corner i, the neighbour across edge (v_i, v_i+1): (F, 3, 4), xyz the
    neighbour's corner opposite the edge, w 1; w 0 (xyz 0) where the edge is on a boundary,
    shared by more than two faces, or by a face wound the other way.

    Vertices are matched by position (seams in UV-mapped meshes duplicate vertices).
    """
    _, pos_id = np.unique(vertices, axis=0, return_inverse=True)
    pid = pos_id.reshape(-1)[faces]  # (F, 3)
    n = len(faces)
    a, b = pid, np.roll(pid, -1, axis=1)
    opposite = np.roll(faces, -2, axis=1)  # corner opposite edge i: v_{i+2}
    # key of the directed edge a -> b and of its consistent twin b -> a
    m = int(pid.max()) + 1
    key = (a * m + b).ravel()
    twin = (b * m + a).ravel()
    order = np.argsort(key, kind="stable")
    sorted_keys = key[order]
    lo = np.searchsorted(sorted_keys, twin, side="left")
    hi = np.searchsorted(sorted_keys, twin, side="right")
    # directed duplicates (same edge in the same direction twice) make the edge non-manifold
    same_lo = np.searchsorted(sorted_keys, key, side="left")
    same_hi = np.searchsorted(sorted_keys, key, side="right")
    ok = (hi - lo == 1) & (same_hi - same_lo == 1)
    out = np.zeros((n * 3, 4))
    match = order[np.minimum(lo, len(order) - 1)][ok]  # flat corner index of the twin edge
    out[ok, :3] = vertices[opposite.ravel()[match]]
    out[ok, 3] = 1.0
    return out.reshape(n, 3, 4)


def _is_closed(mesh: trimesh.Trimesh) -> bool:
    """Watertight, consistently wound with outward normals (then back faces are always hidden
    while the camera is outside the mesh, and can be skipped)."""
    try:
        return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)
    except Exception:  # trimesh raises for degenerate geometry; then simply do not cull
        return False


def auto_max_edge(vertices: NDArray[np.float64]) -> float:
    """The default edge limit: min(DEFAULT_MAX_EDGE, diameter * MAX_EDGE_FRACTION)."""
    diameter = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    return max(min(DEFAULT_MAX_EDGE, diameter * MAX_EDGE_FRACTION), 1e-6)


def _part_arrays(
    mesh: trimesh.Trimesh, max_edge: float | str | None
) -> tuple[NDArray[np.float32], NDArray[np.uint32], int, Any, tuple[float, float, float]]:
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    n = len(vertices)
    if n == 0 or len(faces) == 0:
        raise VisposeError("mesh has no triangles", hint="check the model file")
    if not np.all(np.isfinite(vertices)):
        raise VisposeError("mesh has NaN or infinite vertices", hint="check the model file")
    normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
    uv = np.zeros((n, 2))
    colors = np.ones((n, 4))
    image = None
    base = (0.8, 0.8, 0.8)
    source = COLOR_FLAT
    visual: Any = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind == "texture":
        image, base = _material_image_and_colour(visual)
        if getattr(visual, "uv", None) is not None and len(visual.uv) == n and image is not None:
            uv = np.asarray(visual.uv, dtype=np.float64)
            source = COLOR_TEXTURE
    elif kind in ("vertex", "face"):
        rgba = np.asarray(visual.vertex_colors, dtype=np.float64) / 255.0  # type: ignore[union-attr]
        colors = rgba[:, [2, 1, 0, 3]]
        source = COLOR_VERTEX
    limit = auto_max_edge(vertices) if max_edge == "auto" else max_edge
    if limit is not None:
        attrs = {"normal": normals, "uv": uv, "color": colors}
        vertices, faces, attrs, original = split_long_edges(vertices, faces, attrs, float(limit), MAX_SUBDIVIDED_FACES)
        normals, uv, colors = attrs["normal"], attrs["uv"], attrs["color"]
    else:
        original = np.ones(faces.shape, dtype=bool)
    edge_bits = (original * np.array([1.0, 2.0, 4.0])).sum(axis=1)
    corners = faces.ravel()
    data = np.hstack(
        [
            vertices[corners],
            normals[corners],
            uv[corners],
            colors[corners],
            np.repeat(edge_bits, 3)[:, None],
            neighbour_corners(vertices, faces).reshape(-1, 4),
        ]
    )
    return (
        np.ascontiguousarray(data.astype(np.float32)),
        np.arange(3 * len(faces), dtype=np.uint32).reshape(-1, 3),
        source,
        image,
        base,
    )


def upload_mesh(
    ctx: moderngl.Context,
    mesh: trimesh.Trimesh | trimesh.Scene,
    *,
    texture_filter: str = "linear",
    anisotropy: float = 8.0,
    max_edge: float | str | None = "auto",
) -> MeshHandle:
    """Upload ``mesh`` (object frame, metres) to ``ctx``.

    A ``trimesh.Scene`` becomes one part per geometry (its own texture each). Textures are
    sampled with ``texture_filter``: ``"linear"`` (mipmapped, trilinear, anisotropic up to
    ``anisotropy``: 1 = plain trilinear, which on llvmpipe costs a third less per textured
    pixel than 8) or ``"nearest"`` (crisp, e.g. AprilTag textures). ``max_edge`` (metres;
    ``"auto"``: see :func:`auto_max_edge`; None: never) bounds edge length (conforming splits).
    """
    if texture_filter not in TEXTURE_FILTERS:
        raise VisposeError(
            f"unknown texture filter {texture_filter!r}", hint=f"use one of {', '.join(TEXTURE_FILTERS)}"
        )
    if not 1.0 <= float(anisotropy) <= 16.0:
        raise VisposeError(f"anisotropy must lie in [1, 16], got {anisotropy}", key="anisotropy")
    if isinstance(mesh, trimesh.Scene):
        geoms = [g for g in mesh.dump() if isinstance(g, trimesh.Trimesh)]
    elif isinstance(mesh, trimesh.Trimesh):
        geoms = [mesh]
    else:
        raise VisposeError(f"cannot upload a {type(mesh).__name__}", hint="pass a trimesh.Trimesh or trimesh.Scene")
    if not geoms:
        raise VisposeError("mesh has no triangle geometry", hint="check the model file")
    parts = []
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    n_faces = n_vertices = 0
    for geom in geoms:
        data, faces, source, image, base = _part_arrays(geom, max_edge)
        lo = np.minimum(lo, data[:, :3].min(axis=0))
        hi = np.maximum(hi, data[:, :3].max(axis=0))
        texture = None
        if source == COLOR_TEXTURE:
            bgr = _image_to_bgr(image)
            texture = ctx.texture((bgr.shape[1], bgr.shape[0]), 3, bgr.tobytes(), alignment=1)
            if texture_filter == "nearest":
                texture.filter = (moderngl.NEAREST, moderngl.NEAREST)
            else:
                texture.build_mipmaps()
                texture.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
                texture.anisotropy = float(anisotropy)
        part = MeshPart(
            vbo=ctx.buffer(data.tobytes()),
            n_faces=len(faces),
            color_source=source,
            base_color=base,
            texture=texture,
            closed=_is_closed(geom),
            **_blocks(data[:, :3].astype(np.float64).reshape(-1, 3, 3)),  # type: ignore[arg-type]
        )
        parts.append(part)
        n_faces += len(faces)
        n_vertices += len(data)
    return MeshHandle(parts=parts, bounds=np.stack([lo, hi]).astype(np.float64), n_faces=n_faces, n_vertices=n_vertices)
