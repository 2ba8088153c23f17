"""Triangle meshes (trimesh) of the synthetic scene's parts, ready for ``Renderer.upload``.

* terrain: the stretched height-field grid with its texture (:mod:`uwhandles.synth.terrain`);
* plates: boxes with the origin at the underside centre and vertex colours;
* occluders: mount panels (boxes, as plates), bars (a beam on two legs) and boulders (squashed
  icospheres), vertex-coloured;
* tags: one textured quad per tag in its tag frame, covering :func:`tag_image` with its quiet
  border (corners from :func:`vispose.tagslam.tag_model.texture_to_tag`), facing ``-z_tag``
  (the viewer); all tags of a scene share one atlas texture. Upload with ``texture_filter="nearest"``.

Merging (plates into one mesh, tags into one) keeps the draw calls per frame few: on software
rasterizers each call has a large fixed cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray
from PIL import Image

from uwhandles.synth.terrain import Terrain
from vispose.tagslam.tag_model import tag_image, texture_to_tag

#: Printed ink is not pure black on pure white (grey levels of the tag texture).
TAG_BLACK = 28
TAG_WHITE = 232
#: Tag atlas: texels per tag bit and white padding texels around each tag.
ATLAS_PIXELS_PER_BIT = 4
ATLAS_PAD = 4


def terrain_mesh(terrain: Terrain) -> trimesh.Trimesh:
    """The whole seafloor grid: ``(n + 1)^2`` vertices, ``2 n^2`` triangles facing +z, textured."""
    return terrain_tiles(terrain, 1, pad=0)[0].mesh


@dataclass(frozen=True, eq=False)
class TerrainTile:
    """One tile of the seafloor: its mesh (with its own crop of the texture) and a bounding
    sphere (world centre ``(3,)``, radius m) for view culling."""

    mesh: trimesh.Trimesh
    center: NDArray[np.float64]
    radius: float


def terrain_tiles(terrain: Terrain, tiles: int, pad: int = 4) -> list[TerrainTile]:
    """The seafloor cut into ``tiles x tiles`` meshes (for culling what the camera cannot see).

    Each tile carries the texture crop its texture coordinates reach plus ``pad`` texels on
    every side, so linear filtering is seamless across tile borders (at the finest mip level).
    """
    n = terrain.cells
    X, Y = np.meshgrid(terrain.nodes, terrain.nodes)  # row i at y = nodes[i]
    vertices = np.stack([X.ravel(), Y.ravel(), terrain.heights.astype(np.float64).ravel()], axis=1)
    uv_all = terrain.texture_uv(vertices[:, :2])
    size = terrain.texture.shape[0]
    idx = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    cuts = np.linspace(0, n, tiles + 1).round().astype(int)
    out: list[TerrainTile] = []
    for ti in range(tiles):
        for tj in range(tiles):
            i0, i1, j0, j1 = cuts[ti], cuts[ti + 1], cuts[tj], cuts[tj + 1]
            sub = idx[i0 : i1 + 1, j0 : j1 + 1]
            a, b = sub[:-1, :-1].ravel(), sub[:-1, 1:].ravel()
            c, d = sub[1:, :-1].ravel(), sub[1:, 1:].ravel()
            # counter-clockwise seen from above (+z): a (x0,y0), b (x1,y0), d (x1,y1), c (x0,y1)
            faces_global = np.concatenate([np.stack([a, b, d], axis=1), np.stack([a, d, c], axis=1)])
            used = sub.ravel()
            remap = np.full(idx.size, -1, dtype=np.int64)
            remap[used] = np.arange(used.size)
            faces = remap[faces_global]
            verts = vertices[used]
            uv = uv_all[used]
            # texel crop covering the tile's texture coordinates (v = 1 is texel row 0)
            c0 = max(0, int(np.floor(uv[:, 0].min() * size)) - pad)
            c1 = min(size, int(np.ceil(uv[:, 0].max() * size)) + pad)
            r0 = max(0, int(np.floor((1.0 - uv[:, 1].max()) * size)) - pad)
            r1 = min(size, int(np.ceil((1.0 - uv[:, 1].min()) * size)) + pad)
            crop = terrain.texture[r0:r1, c0:c1]
            uv_crop = np.stack(
                [(uv[:, 0] * size - c0) / (c1 - c0), (uv[:, 1] * size - (size - r1)) / (r1 - r0)], axis=1
            )
            image = Image.fromarray(np.ascontiguousarray(crop[:, :, ::-1]))
            material = trimesh.visual.material.SimpleMaterial(image=image)
            visual = trimesh.visual.TextureVisuals(uv=uv_crop, material=material)
            mesh = trimesh.Trimesh(verts, faces, visual=visual, process=False)
            centre = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
            radius = float(np.max(np.linalg.norm(verts - centre, axis=1)))
            out.append(TerrainTile(mesh, centre, radius))
    return out


def plate_mesh(extents: tuple[float, float, float], color_rgb: tuple[int, int, int]) -> trimesh.Trimesh:
    """A box of ``extents`` (x, y, thickness) with its underside centre at the origin."""
    box = trimesh.creation.box(extents=extents)
    box.apply_translation([0.0, 0.0, extents[2] / 2])
    box.visual = trimesh.visual.ColorVisuals(box, vertex_colors=np.tile([*color_rgb, 255], (len(box.vertices), 1)))
    return box


def tag_texture(tag_id: int, family: str, border_bits: int, pixels_per_bit: int = 1) -> NDArray[np.uint8]:
    """The tag's printed image ``(S, S)`` uint8 with ink grey levels (row 0 = top)."""
    img = tag_image(tag_id, family, border_bits=border_bits, pixels_per_bit=pixels_per_bit)
    return np.where(img > 127, TAG_WHITE, TAG_BLACK).astype(np.uint8)


def tag_mesh(tag_id: int, size: float, family: str = "tag36h11", border_bits: int = 1) -> trimesh.Trimesh:
    """A quad over the whole tag image (quiet border included) in the tag frame, facing -z."""
    return tags_mesh([(tag_id, size, np.eye(4))], family, border_bits)


def tags_mesh(
    tags: list[tuple[int, float, NDArray[np.float64]]], family: str = "tag36h11", border_bits: int = 1
) -> trimesh.Trimesh:
    """All tags ``(id, size, frame_T_tag)`` as one mesh over one texture atlas (one draw call).

    Each tag is a quad over its whole image (quiet border included) facing ``-z_tag``; its atlas
    cell is surrounded by ``PAD`` white texels so that nearest-texel sampling never reaches a
    neighbour. Upload with ``texture_filter="nearest"``.
    """
    ppb = ATLAS_PIXELS_PER_BIT
    images = [tag_texture(tid, family, border_bits, ppb) for tid, _, _ in tags]
    side = images[0].shape[0]
    cell = side + 2 * ATLAS_PAD
    cols = int(np.ceil(np.sqrt(len(tags))))
    rows = int(np.ceil(len(tags) / cols))
    atlas = np.full((rows * cell, cols * cell), TAG_WHITE, np.uint8)
    tex_uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # tl, tr, br, bl of an image
    vertices, faces, uvs = [], [], []
    for k, ((_, size, frame_T_tag), img) in enumerate(zip(tags, images)):
        r0, c0 = (k // cols) * cell + ATLAS_PAD, (k % cols) * cell + ATLAS_PAD
        atlas[r0 : r0 + side, c0 : c0 + side] = img
        corners = texture_to_tag(tex_uv, size, family, border_bits)
        frame = np.asarray(frame_T_tag, np.float64)
        vertices.append(corners @ frame[:3, :3].T + frame[:3, 3])
        faces.append(np.array([[0, 2, 1], [0, 3, 2]]) + 4 * k)  # (TR - TL) x (BR - TL) flipped: -z
        col = (c0 + tex_uv[:, 0] * side) / atlas.shape[1]
        row = (r0 + tex_uv[:, 1] * side) / atlas.shape[0]
        uvs.append(np.stack([col, 1.0 - row], axis=1))  # trimesh: v = 0 at the image bottom
    image = Image.fromarray(np.repeat(atlas[:, :, None], 3, axis=2))
    visual = trimesh.visual.TextureVisuals(
        uv=np.concatenate(uvs), material=trimesh.visual.material.SimpleMaterial(image=image)
    )
    return trimesh.Trimesh(np.concatenate(vertices), np.concatenate(faces), visual=visual, process=False)


def plates_mesh(
    plates: list[tuple[tuple[float, float, float], tuple[int, int, int], NDArray[np.float64]]],
) -> trimesh.Trimesh:
    """Several plates ``(extents, colour, frame_T_plate)`` as one vertex-coloured mesh."""
    parts = []
    for extents, color, frame_T_plate in plates:
        m = plate_mesh(extents, color)
        m.apply_transform(np.asarray(frame_T_plate, np.float64))
        parts.append(m)
    merged = trimesh.util.concatenate(parts)
    assert isinstance(merged, trimesh.Trimesh)
    return merged


def occluders_mesh(
    occluders: list[tuple[str, tuple[float, float, float], tuple[int, int, int], NDArray[np.float64]]],
) -> trimesh.Trimesh | None:
    """The occluders ``(kind, extents, colour, world_T_occ)`` as one vertex-coloured mesh
    (:class:`uwhandles.synth.scene.OccluderSpec`: ``panel`` a box standing on its frame's origin,
    ``bar`` a beam along x on two legs standing there, ``boulder`` a unit sphere scaled by
    ``extents``); ``None`` when there are none."""
    parts = []
    for kind, extents, color, world_T_occ in occluders:
        if kind == "panel":
            m = plate_mesh(extents, color)
        elif kind == "bar":
            length, section, height = extents
            beam = plate_mesh((length, section, section), color)
            beam.apply_translation([0.0, 0.0, height - section])
            legs = [plate_mesh((section, section, height), color) for _ in range(2)]
            legs[0].apply_translation([(section - length) / 2, 0.0, 0.0])
            legs[1].apply_translation([(length - section) / 2, 0.0, 0.0])
            bar = trimesh.util.concatenate([beam, *legs])
            assert isinstance(bar, trimesh.Trimesh)
            m = bar
        elif kind == "boulder":
            m = trimesh.creation.icosphere(subdivisions=2)
            m.apply_scale(extents)
            m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=np.tile([*color, 255], (len(m.vertices), 1)))
        else:
            raise ValueError(f"unknown occluder kind {kind!r}")
        m.apply_transform(np.asarray(world_T_occ, np.float64))
        parts.append(m)
    if not parts:
        return None
    merged = trimesh.util.concatenate(parts)
    assert isinstance(merged, trimesh.Trimesh)
    return merged


__all__ = [
    "TerrainTile",
    "occluders_mesh",
    "plate_mesh",
    "plates_mesh",
    "tag_mesh",
    "tag_texture",
    "tags_mesh",
    "terrain_mesh",
    "terrain_tiles",
]
