"""The synthetic scene: seafloor, mount plates with handles and 2-inch tags, 4-inch tag plates.

Follows the paper's data collection (Sec. IV-A): the three handles are dispersed within reach of
the manipulator, each standing on a mount plate that carries several 2-inch tag36h11 stickers,
and four metal plates with 4-inch tags are scattered around them. Tag ids are unique.

Occluders (UWHandles' handles are often partly hidden by their mounts, each other and rocks):
beside each handle stand ``occluders_per_handle`` of them, drawn after everything else from the
scene's generator (so the rest of the scene is the same with or without them): mount panels
(upright slabs on the seafloor beside the mount plate, facing the handle, as tall as it),
boulders (squashed spheres on the seafloor beside the plate) and mount bars (a beam on two legs
across the plate, just beside the handle, at up to its height: they hide it from above), in
turn, each kept off the tag plates and the other mounts.

Frames: world ``z`` up (see :mod:`uwhandles.synth.terrain`). A plate frame has its origin at the
centre of the plate's underside, ``z`` along the bed normal, ``x`` along its yaw. Tag frames are
:mod:`vispose.tagslam.tag_model`'s (``z`` into the tag face), so a tag lying face up has
``z_tag = -n_plate``. Handle models stand with model ``+y`` along the plate normal and their
lowest point (``y`` minimum, the mount end) on the plate's top face.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uwhandles.synth.terrain import BedPlane, Footprint, Terrain, make_terrain
from vispose.errors import VisposeError
from vispose.transforms import make_T
from vispose.typing import F64

#: Tag sizes (black-border edge, metres): 4-inch plate tags, 2-inch mount-plate stickers.
PLATE_TAG_SIZE = 0.1016
MOUNT_TAG_SIZE = 0.0508
TAG_FAMILY = "tag36h11"
#: White quiet-zone cells printed around each tag's black square.
TAG_BORDER_BITS = 1
MOUNT_PLATE = (0.23, 0.23, 0.006)  # x, y extents and thickness (m)
TAG_PLATE = (0.17, 0.17, 0.005)
STICKER_LIFT = 0.0005  # stickers sit this far above the plate top (no depth fighting)
TERRAIN_EXTENT = 10.0  # metres across the seafloor square
N_TAG_PLATES = 4
HANDLE_MODELS = ("umichhandle", "soihandle", "whoihandle")
#: Occluders beside each handle in every preset (mount panels and boulders) ...
OCCLUDERS_PER_HANDLE = 4
#: ... and the most ``--occluders`` takes.
MAX_OCCLUDERS_PER_HANDLE = 8
PANEL_WIDTH = (0.08, 0.2)  # m across
PANEL_HEIGHT = (0.12, 0.3)  # m above the seafloor (the handles stand 0.125-0.205 m)
PANEL_THICKNESS = 0.015
PANEL_DISTANCE = (0.125, 0.18)  # m from the handle: beside the 0.23 m mount plate
BOULDER_RADIUS = (0.08, 0.16)
BOULDER_DISTANCE = (0.17, 0.25)  # m from the handle, centre on the seafloor
BOULDER_SQUASH = (0.6, 1.0)  # height / radius
BAR_LENGTH = 0.38  # m between the legs' outer faces (legs outside the plate's edges)
BAR_HEIGHT = (0.1, 0.24)  # m of its top above the plate top
BAR_OFFSET = (0.0, 0.05)  # m of its axis beside the handle's
BAR_SECTION = 0.028  # m, the beam's and the legs' square section


@dataclass(frozen=True)
class PlateSpec:
    """A plate: ``kind`` ``"mount"`` or ``"tag"``, ``world_T_plate`` (4, 4), extents (m), colour
    (r, g, b) uint8 for its vertex colours."""

    name: str
    kind: str
    world_T_plate: F64
    extents: tuple[float, float, float]
    color_rgb: tuple[int, int, int]

    def world_T_top(self) -> F64:
        """The frame at the centre of the plate's top face (same axes as the plate frame)."""
        return self.world_T_plate @ make_T(np.eye(3), [0.0, 0.0, self.extents[2]])


@dataclass(frozen=True)
class TagSpec:
    """One printed tag: id, size (black-border edge, m), ``world_T_tag`` (tag_model's frame)."""

    tag_id: int
    size: float
    world_T_tag: F64
    plate: str


@dataclass(frozen=True)
class ObjectSpec:
    """One handle instance: ``object_id`` (>= 1), registry model name, ``world_T_obj``."""

    object_id: int
    model: str
    world_T_obj: F64
    plate: str


@dataclass(frozen=True)
class OccluderSpec:
    """One occluder: ``kind`` ``"panel"`` (a box, origin at its underside centre, ``extents``
    x, y, height), ``"bar"`` (a beam along x on two legs, origin below its middle, ``extents``
    length, section, height) or ``"boulder"`` (a unit sphere scaled by ``extents`` about its centre),
    ``world_T_occ`` (4, 4), its colour (r, g, b) uint8 and the handle it stands beside."""

    kind: str
    world_T_occ: F64
    extents: tuple[float, float, float]
    color_rgb: tuple[int, int, int]
    object_id: int


@dataclass(frozen=True)
class Scene:
    """Everything static in a sequence (the camera path is in :mod:`uwhandles.synth.trajectory`).

    ``anchor_tag``: the 4-inch tag that fixes tag SLAM's world frame (``generate`` picks the one
    best seen along the camera path; :func:`build_scene` sets tag 0).
    """

    terrain: Terrain
    plates: tuple[PlateSpec, ...]
    tags: tuple[TagSpec, ...]
    objects: tuple[ObjectSpec, ...]
    anchor_tag: int
    occluders: tuple[OccluderSpec, ...] = ()

    def object_centers(self) -> F64:
        """World positions ``(N, 3)`` of the handle origins."""
        return np.array([o.world_T_obj[:3, 3] for o in self.objects])

    def plate_centers(self) -> F64:
        return np.array([p.world_T_top()[:3, 3] for p in self.plates])


def _frame_on_bed(bed: BedPlane, yaw: float) -> F64:
    """Plate frame: z = bed normal, x = the yaw direction projected onto the bed."""
    n = bed.normal()
    d = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    x = d - n * float(d @ n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    origin = np.array([*bed.footprint.center_xy, bed.z_at(np.asarray(bed.footprint.center_xy))])
    return make_T(np.stack([x, y, n], axis=1), origin)


def _sticker_pose(world_T_top: F64, offset_xy: tuple[float, float], yaw: float) -> F64:
    """``world_T_tag`` of a sticker lying face up on a plate top at ``offset_xy``, rotated by yaw."""
    c, s = math.cos(yaw), math.sin(yaw)
    x = np.array([c, s, 0.0])
    z = np.array([0.0, 0.0, -1.0])  # into the tag face = into the plate
    y = np.cross(z, x)
    top_T_tag = make_T(np.stack([x, y, z], axis=1), [offset_xy[0], offset_xy[1], STICKER_LIFT])
    return world_T_top @ top_T_tag


def _sample_layout(
    rng: np.random.Generator,
) -> tuple[list[tuple[float, float, float]], list[tuple[float, float, float]]]:
    """Mount-plate and tag-plate (x, y, yaw) in the manipulator's reach, non-overlapping."""
    for _ in range(200):
        mounts: list[tuple[float, float, float]] = []
        tries = 0
        while len(mounts) < len(HANDLE_MODELS) and tries < 500:
            tries += 1
            r = 0.5 * math.sqrt(rng.uniform(0.0, 1.0))
            a = rng.uniform(0.0, 2 * math.pi)
            x, y = r * math.cos(a), r * math.sin(a)
            if all(math.hypot(x - mx, y - my) > 0.42 for mx, my, _ in mounts):
                mounts.append((x, y, float(rng.uniform(0.0, 2 * math.pi))))
        plates: list[tuple[float, float, float]] = []
        while len(plates) < N_TAG_PLATES and tries < 2000:
            tries += 1
            r = rng.uniform(0.35, 0.85)
            a = rng.uniform(0.0, 2 * math.pi)
            x, y = r * math.cos(a), r * math.sin(a)
            others = [(mx, my) for mx, my, _ in mounts] + [(px, py) for px, py, _ in plates]
            if all(math.hypot(x - ox, y - oy) > 0.36 for ox, oy in others):
                plates.append((x, y, float(rng.uniform(0.0, 2 * math.pi))))
        if len(mounts) == len(HANDLE_MODELS) and len(plates) == N_TAG_PLATES:
            return mounts, plates
    raise VisposeError("could not lay out the synthetic scene", hint="try another --seed")  # pragma: no cover


def _metal(rng: np.random.Generator, base: tuple[int, int, int], spread: int) -> tuple[int, int, int]:
    j = rng.integers(-spread, spread + 1, 3)
    return (
        int(np.clip(base[0] + j[0], 0, 255)),
        int(np.clip(base[1] + j[1], 0, 255)),
        int(np.clip(base[2] + j[2], 0, 255)),
    )


def _occluders(
    rng: np.random.Generator, terrain: Terrain, plates: list[PlateSpec], objects: list[ObjectSpec], per_handle: int
) -> tuple[OccluderSpec, ...]:
    """``per_handle`` occluders beside each handle: panel, boulder, bar, panel, ... in random
    directions, clear of the plates they do not belong to."""
    keep_clear = [(p.world_T_top()[:3, 3], math.hypot(p.extents[0], p.extents[1]) / 2, p.name) for p in plates]
    out: list[OccluderSpec] = []
    by_name = {p.name: p for p in plates}
    for obj in objects:
        for k in range(per_handle):
            if k % 3 == 2:  # a bar across the mount plate, on the plate's top
                yaw = float(rng.uniform(0.0, math.pi))
                side = float(rng.choice([-1.0, 1.0])) * float(rng.uniform(*BAR_OFFSET))
                top = by_name[obj.plate].world_T_top()
                top_T_bar = make_T(
                    np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1.0]]),
                    [-side * math.sin(yaw), side * math.cos(yaw), 0.0],
                )
                extents = (BAR_LENGTH, BAR_SECTION, float(rng.uniform(*BAR_HEIGHT)))
                out.append(OccluderSpec("bar", top @ top_T_bar, extents, _metal(rng, (58, 60, 64), 10), obj.object_id))
                continue
            panel = k % 3 == 0
            for _ in range(50):
                a = float(rng.uniform(0.0, 2 * math.pi))
                d = float(rng.uniform(*(PANEL_DISTANCE if panel else BOULDER_DISTANCE)))
                size = float(rng.uniform(*(PANEL_WIDTH if panel else BOULDER_RADIUS)))
                xy = obj.world_T_obj[:2, 3] + d * np.array([math.cos(a), math.sin(a)])
                reach = size / 2 if panel else size
                if all(
                    np.linalg.norm(xy - c[:2]) > rad + reach + 0.02 for c, rad, name in keep_clear if name != obj.plate
                ):
                    break
            else:
                continue  # pragma: no cover - no free spot beside this handle
            ground = float(terrain.height_at(xy[None, :])[0])
            if panel:  # x across, facing the handle; sunk 3 cm into the seafloor
                c, s = -math.sin(a), math.cos(a)
                R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                h = float(rng.uniform(*PANEL_HEIGHT))
                world_T_occ = make_T(R, [xy[0], xy[1], ground - 0.03])
                extents = (size, PANEL_THICKNESS, h + 0.03)
                color = _metal(rng, (62, 64, 68), 12)
            else:
                yaw = float(rng.uniform(0.0, 2 * math.pi))
                c, s = math.cos(yaw), math.sin(yaw)
                squash = float(rng.uniform(*BOULDER_SQUASH))
                R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
                world_T_occ = make_T(R, [xy[0], xy[1], ground - 0.2 * size * squash])
                extents = (size, size * float(rng.uniform(0.7, 1.0)), size * squash)
                color = _metal(rng, (96, 90, 78), 18)
            out.append(OccluderSpec("panel" if panel else "boulder", world_T_occ, extents, color, obj.object_id))
    return tuple(out)


def build_scene(
    rng: np.random.Generator,
    model_base_y: dict[str, float],
    *,
    texture_size: int = 1024,
    terrain_cells: int = 160,
    n_rocks: int = 60,
    occluders_per_handle: int = OCCLUDERS_PER_HANDLE,
) -> Scene:
    """Lay out and build a scene from ``rng``.

    ``model_base_y``: for each handle model, the smallest model-frame ``y`` of its mesh (the end
    that stands on the mount plate). ``occluders_per_handle``: panels and boulders beside each
    handle (0: none), drawn last from ``rng``.
    """
    mounts, tag_plates = _sample_layout(rng)
    footprints = [Footprint((x, y), (MOUNT_PLATE[0] / 2, MOUNT_PLATE[1] / 2), yaw) for x, y, yaw in mounts]
    footprints += [Footprint((x, y), (TAG_PLATE[0] / 2, TAG_PLATE[1] / 2), yaw) for x, y, yaw in tag_plates]
    terrain, beds = make_terrain(rng, TERRAIN_EXTENT, texture_size, terrain_cells, footprints, n_rocks)

    plates: list[PlateSpec] = []
    tags: list[TagSpec] = []
    objects: list[ObjectSpec] = []
    # 4-inch plates first: their tags get ids 0..3 and the first is the anchor
    for k, bed in enumerate(beds[len(mounts) :]):
        world_T_plate = _frame_on_bed(bed, bed.footprint.yaw)
        plate = PlateSpec(f"tag_plate_{k}", "tag", world_T_plate, TAG_PLATE, _metal(rng, (150, 150, 158), 14))
        plates.append(plate)
        yaw = float(rng.uniform(-0.15, 0.15)) + math.pi / 2 * int(rng.integers(0, 4))
        tags.append(TagSpec(k, PLATE_TAG_SIZE, _sticker_pose(plate.world_T_top(), (0.0, 0.0), yaw), plate.name))
    next_id = 10
    half = MOUNT_PLATE[0] / 2 - 0.0508 * (8 + 2 * TAG_BORDER_BITS) / 8 / 2 - 0.008
    for i, (model, bed) in enumerate(zip(HANDLE_MODELS, beds[: len(mounts)])):
        world_T_plate = _frame_on_bed(bed, bed.footprint.yaw)
        plate = PlateSpec(f"mount_plate_{i}", "mount", world_T_plate, MOUNT_PLATE, _metal(rng, (70, 74, 80), 10))
        plates.append(plate)
        top = plate.world_T_top()
        corners = [(half, half), (-half, half), (-half, -half), (half, -half)]
        n_stickers = int(rng.integers(3, 5))
        for corner in [corners[j] for j in sorted(rng.choice(4, n_stickers, replace=False))]:
            yaw = float(rng.uniform(-0.2, 0.2)) + math.pi / 2 * int(rng.integers(0, 4))
            tags.append(TagSpec(next_id, MOUNT_TAG_SIZE, _sticker_pose(top, corner, yaw), plate.name))
            next_id += 1
        # the handle stands on the plate centre: model +y along the plate normal, random yaw
        spin = float(rng.uniform(0.0, 2 * math.pi))
        c, s = math.cos(spin), math.sin(spin)
        top_R_obj = np.array([[c, 0.0, s], [s, 0.0, -c], [0.0, 1.0, 0.0]])  # columns: model x, y, z in top frame
        base = model_base_y[model]
        top_T_obj = make_T(top_R_obj, -top_R_obj @ np.array([0.0, base, 0.0]))
        objects.append(ObjectSpec(i + 1, model, top @ top_T_obj, plate.name))
    occluders = _occluders(rng, terrain, plates, objects, occluders_per_handle)
    return Scene(terrain, tuple(plates), tuple(tags), tuple(objects), anchor_tag=0, occluders=occluders)


__all__ = [
    "HANDLE_MODELS",
    "MOUNT_TAG_SIZE",
    "OCCLUDERS_PER_HANDLE",
    "PLATE_TAG_SIZE",
    "TAG_BORDER_BITS",
    "TAG_FAMILY",
    "ObjectSpec",
    "OccluderSpec",
    "PlateSpec",
    "Scene",
    "TagSpec",
    "build_scene",
]
