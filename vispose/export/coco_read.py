"""Reading and validating the COCO files ``vispose export`` writes (docs/format.md); the writer
is :mod:`vispose.export.coco`.

Readers never trust their inputs: every image, camera, category and annotation is checked here
once, and ``vispose cull``, ``vispose contact-sheet`` and the toolkit (``uwhandles.dataset`` /
``uwhandles.metrics`` / training) work on the validated :class:`CocoDataset`. The raw JSON
entries are kept (``raw_cameras`` etc., and any other top-level key in ``extra``) so that cull,
merge and split write every field they were given, including ones this reader does not interpret.

Poses: ``cam_R_m2c`` / ``cam_t_m2c`` (object -> camera, metres) are preferred; ``pose``
(pose7 ``x, y, z, qw, qx, qy, qz``) is used when they are absent. Arrays over annotations are
in the order of ``annotations``: ``R (N, 3, 3)``, ``t (N, 3)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel, camera_from_dict
from vispose.errors import VisposeError
from vispose.export.coco import annotation_ignored
from vispose.export.coco_fields import check_annotation_fields, check_category_fields, check_image_fields
from vispose.io_utils import load_json
from vispose.keyed import REQUIRED, Keyed
from vispose.models import Symmetry, load_mesh, mesh_diameter, parse_symmetry
from vispose.typing import F64

if TYPE_CHECKING:
    import trimesh

_REEXPORT = "re-export the annotations"

#: Ids (of images, cameras, categories, annotations) and frame indices are integers of
#: magnitude below this: every JSON reader (JavaScript's included) holds them exactly, and they
#: fit the int64 arrays the toolkit builds from them.
MAX_ID = 2**53


def read_id(node: Keyed, default: Any = REQUIRED, *, what: str = "id") -> Any:
    """An id (or index) of magnitude below :data:`MAX_ID`; ``default`` where the key is absent."""
    return node.int(default, min=-(MAX_ID - 1), max=MAX_ID - 1, what=f"an integer {what} within +-2**53")


#: The top-level keys this reader interprets (any other is kept as it is in ``CocoDataset.extra``).
_SECTIONS = ("info", "images", "cameras", "annotations", "categories")


@dataclass(frozen=True)
class Category:
    """One object category (a handle type): ``symmetry`` in the model frame, ``diameter`` in metres."""

    id: int
    name: str
    symmetry: Symmetry
    diameter: float | None = None
    model_file: str | None = None


@dataclass(frozen=True)
class CocoDataset:
    """A validated COCO export.

    ``images``/``annotations``/``categories``/``cameras`` are keyed by id (annotations also as
    an ordered tuple). ``R``/``t``/``has_pose`` are arrays over ``annotations`` (rows of a
    pose-less annotation are NaN when ``require_poses=False``).
    """

    path: Path | None
    info: dict[str, Any]
    images: dict[int, dict[str, Any]]
    cameras: dict[int, CameraModel]
    raw_cameras: tuple[dict[str, Any], ...]
    categories: dict[int, Category]
    raw_categories: tuple[dict[str, Any], ...]
    annotations: tuple[dict[str, Any], ...]
    R: F64
    t: F64
    has_pose: NDArray[np.bool_]
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def where(self) -> str:
        return str(self.path) if self.path is not None else "<coco>"

    def annotation_index(self) -> dict[int, int]:
        """Annotation id -> row in ``annotations`` / ``R`` / ``t``."""
        return {int(a["id"]): i for i, a in enumerate(self.annotations)}

    def sequence_of(self, image_id: int) -> str:
        """The image's ``sequence`` (``""`` when the export named none)."""
        return str(self.images[image_id].get("sequence") or "")

    def camera_of(self, image_id: int) -> CameraModel | None:
        cam_id = self.images[image_id].get("camera_id")
        return self.cameras.get(cam_id) if cam_id is not None else None

    def category_by_name(self) -> dict[str, Category]:
        return {c.name: c for c in self.categories.values()}

    def ignored(self) -> NDArray[np.bool_]:
        """``ignore`` flag per annotation."""
        return np.array([annotation_ignored(a) for a in self.annotations], dtype=bool)


def parse_pose(entry: Keyed) -> tuple[F64, F64] | None:
    """``(R (3,3), t (3,))`` of an annotation/prediction, or None when it carries no pose.

    Uses ``cam_R_m2c``/``cam_t_m2c`` when both are present, else ``pose`` (pose7).
    """
    if "cam_R_m2c" in entry and "cam_t_m2c" in entry:
        R = entry["cam_R_m2c"].floats(9, flatten=True, hint=_REEXPORT).reshape(3, 3)
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
            raise entry["cam_R_m2c"].fail("cam_R_m2c is not a rotation matrix")
        return R, entry["cam_t_m2c"].floats(3, hint=_REEXPORT)
    if "pose" in entry:
        T = entry["pose"].pose7()
        return T[:3, :3], T[:3, 3]
    return None


def _list(doc: Keyed, name: str, required: bool = True) -> list[Keyed]:
    node = doc[name]
    if node.optional() is None and not required:
        return []
    if not node.is_list:
        raise node.fail(f"COCO file has no '{name}' list", "is this a vispose COCO export?")
    return node.list()


def parse_category(entry: Keyed) -> Category:
    """One ``categories`` entry (its symmetry, diameter and model file checked)."""
    entry.expect_map(what="a category object")
    diameter = entry["diameter"].float(None, positive=True, what="a positive number (metres)")
    check_category_fields(entry)
    return Category(
        read_id(entry["id"]),
        entry["name"].str(nonempty=True, what="a non-empty category name"),
        parse_symmetry(entry["symmetry"]),
        diameter,
        entry["model_file"].str(None),
    )


def _images(raw_images: list[Keyed]) -> dict[int, Keyed]:
    images: dict[int, Keyed] = {}
    for img in raw_images:
        if not img.is_map or "id" not in img or not isinstance(img.value.get("file_name"), str):
            raise img.fail("image entry lacks id or file_name")
        img["file_name"].str(nonempty=True, what="a file name")  # no NUL: it becomes a path
        iid = read_id(img["id"])
        if iid in images:
            raise img.fail(f"duplicate image id {iid}")
        read_id(img["frame_index"], None, what="frame index")
        img["world_T_cam"].pose7(None)  # the camera pose of a posed frame (crops carry it on)
        for dim in ("width", "height"):
            img[dim].int(min=1, what="a positive integer")
        check_image_fields(img)
        images[iid] = img
    return images


def _cameras(raw_cameras: list[Keyed], images: dict[int, Keyed]) -> dict[int, CameraModel]:
    cameras: dict[int, CameraModel] = {}
    for cam in raw_cameras:
        cam.expect_map(what="a camera object")
        cameras[read_id(cam["id"])] = cam.check(camera_from_dict, what="camera")
    for iid, img in images.items():
        cam_id = read_id(img["camera_id"], None)
        if cam_id is not None and cam_id not in cameras:
            raise img["camera_id"].fail(f"image {iid} names unknown camera_id {cam_id}")
        # an image without camera_id belongs to the file's only camera (as every consumer reads it)
        only = next(iter(cameras.values())) if len(cameras) == 1 else None
        camera = cameras.get(cam_id) if cam_id is not None else only
        if camera is not None and (img.value["width"], img.value["height"]) != (camera.width, camera.height):
            raise img["width"].fail(
                f"image {iid} is {img.value['width']}x{img.value['height']} but its camera is "
                f"{camera.width}x{camera.height}",
                hint="use the calibration of the camera that took the images",
            )
    return cameras


def _categories(raw_categories: list[Keyed]) -> dict[int, Category]:
    categories: dict[int, Category] = {}
    for cat in raw_categories:
        c = parse_category(cat)
        if c.id in categories:
            raise cat.fail(f"duplicate category id {c.id}")
        if any(o.name == c.name for o in categories.values()):
            raise cat.fail(f"duplicate category name {c.name!r}")
        categories[c.id] = c
    return categories


def _annotation_poses(
    anns: list[Keyed], images: dict[int, Keyed], categories: dict[int, Category], require_poses: bool
) -> tuple[F64, F64, NDArray[np.bool_]]:
    """``R (N, 3, 3)``, ``t (N, 3)`` and ``has_pose (N,)`` of the checked annotations."""
    R = np.full((len(anns), 3, 3), np.nan)
    t = np.full((len(anns), 3), np.nan)
    has_pose = np.zeros(len(anns), dtype=bool)
    seen: set[int] = set()
    for i, ann in enumerate(anns):
        ann.expect_map(what="an annotation object")
        aid = read_id(ann["id"])
        if aid in seen:
            raise ann.fail(f"duplicate annotation id {aid}")
        seen.add(aid)
        image_id = read_id(ann["image_id"])
        if image_id not in images:
            raise ann["image_id"].fail(f"unknown image_id {ann['image_id'].value!r}")
        if read_id(ann["category_id"]) not in categories:
            raise ann["category_id"].fail(f"unknown category_id {ann['category_id'].value!r}")
        check_annotation_fields(ann, images[image_id].value)
        pose = parse_pose(ann)
        if pose is None:
            if require_poses:
                raise ann.fail(
                    "annotation has no 6D pose (cam_R_m2c/cam_t_m2c or pose)",
                    hint="use a COCO file written by 'vispose export' (plain COCO has no poses)",
                )
            continue
        R[i], t[i] = pose
        has_pose[i] = True
    return R, t, has_pose


def dataset_from_dict(data: Any, path: Path | str | None = None, *, require_poses: bool = True) -> CocoDataset:
    """Validate a parsed COCO export; see :func:`load_coco`."""
    doc = Keyed(data, path if path is not None else "<coco>")
    if not doc.is_map:
        raise doc.fail("a COCO file must be a JSON object", hint="is this a predictions list?")
    raw_images = _list(doc, "images")
    anns = _list(doc, "annotations")
    raw_categories = _list(doc, "categories")
    raw_cameras = _list(doc, "cameras", required=False)
    images = _images(raw_images)
    cameras = _cameras(raw_cameras, images)
    categories = _categories(raw_categories)
    R, t, has_pose = _annotation_poses(anns, images, categories, require_poses)
    raw_info = data.get("info")
    info: dict[str, Any] = dict(raw_info) if isinstance(raw_info, dict) else {}
    return CocoDataset(
        path=Path(path) if path is not None else None,
        info=info,
        images={iid: img.value for iid, img in images.items()},
        cameras=cameras,
        raw_cameras=tuple(c.value for c in raw_cameras),
        categories=categories,
        raw_categories=tuple(c.value for c in raw_categories),
        annotations=tuple(a.value for a in anns),
        R=R,
        t=t,
        has_pose=has_pose,
        extra={k: v for k, v in data.items() if k not in _SECTIONS},
    )


def category_model_units(ds: CocoDataset) -> dict[int, float | None]:
    """Each category's ``model_units`` (metres per unit of its ``model_file``), ``None`` where the
    file gives no positive number."""
    raw = {r.get("id"): r for r in ds.raw_categories if isinstance(r, dict)}
    out: dict[int, float | None] = {}
    for cid in ds.categories:
        u = raw.get(cid, {}).get("model_units")
        out[cid] = float(u) if isinstance(u, int | float) and not isinstance(u, bool) and u > 0 else None
    return out


def load_category_mesh(
    path: str | Path, units: float | None, diameter: float | None, *, allow_outside: bool = False
) -> trimesh.Trimesh:
    """A COCO category's mesh in metres: ``model_units`` metres per unit when given, else scaled so
    that its diameter is the category's ``diameter``, else as the file is (metres)."""
    mesh = load_mesh(path, units=units if units else 1.0, allow_outside=allow_outside)
    if not units and diameter:
        mesh.apply_scale(float(diameter) / max(mesh_diameter(mesh), 1e-12))
    return mesh


def load_coco(path: str | Path, *, require_poses: bool = True) -> CocoDataset:
    """Load and validate a COCO export. Bad structure, unknown ids, NaN values, or (with
    ``require_poses``) an annotation without a pose raise :class:`VisposeError` naming the key.
    So does an export that was killed while putting its files in place (its masks may not
    match this file yet; the next ``vispose export`` to it completes it)."""
    from vispose.export.staging import journal_path

    if journal_path(path).is_file():
        raise VisposeError(
            "this export was interrupted while putting its files in place (its journal is beside it)",
            path=path,
            hint="run the same vispose export again: it completes the interrupted one first",
        )
    return dataset_from_dict(load_json(path, "COCO annotation file"), path, require_poses=require_poses)


def dataset_to_dict(ds: CocoDataset) -> dict[str, Any]:
    """The JSON form of ``ds`` (the raw entries it was read from, other top-level keys included)."""
    return {
        "info": ds.info,
        "images": list(ds.images.values()),
        "cameras": list(ds.raw_cameras),
        "annotations": list(ds.annotations),
        "categories": list(ds.raw_categories),
        **ds.extra,
    }


__all__ = [
    "Category",
    "CocoDataset",
    "dataset_from_dict",
    "dataset_to_dict",
    "MAX_ID",
    "load_coco",
    "parse_category",
    "parse_pose",
]
