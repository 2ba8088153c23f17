"""Training data: a COCO export (``vispose export``) turned into ROI samples, and image downsampling.

:func:`load_roi_set` reads the export with :func:`vispose.export.coco_read.load_coco`, keeps the
usable ROIs, and computes per ROI its frame (:mod:`uwhandles.train.roi`), the translation
targets (normalised offset, distance along the ray) and the apparent orientation target
``R_p = R_adj R`` (Eqs. 11-17, :func:`vispose.spherical.apparent_rotation`).

Images are read as BGR uint8 (:func:`vispose.sequence.load_image`, which checks their size
against the camera) and downsampled by the variant's factor with area interpolation; the camera
is scaled with :meth:`KannalaBrandt.scaled` so that pixels and model stay consistent.

Boxes: COCO ``bbox = [x, y, w, h]`` covers pixels ``x .. x + w - 1`` (pixel centres at integers),
so its edges are ``x - 0.5`` and ``x + w - 0.5``; downsampled by ``1/s`` they become
``x / s - 0.5`` and ``(x + w) / s - 0.5``.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray

from uwhandles.train.roi import RoiFrames, frame_kind, offsets_from_translation, roi_frames, roi_geometry
from vispose import spherical
from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.export.coco import annotation_ignored
from vispose.export.coco_read import CocoDataset, category_model_units, load_coco
from vispose.models import Symmetry
from vispose.sequence import load_image
from vispose.transforms import matrix_to_quat
from vispose.typing import F64, I64


@dataclass(frozen=True)
class CategoryTable:
    """The categories a network knows, in class-index order (stored in checkpoints)."""

    ids: tuple[int, ...]
    names: tuple[str, ...]
    symmetries: tuple[Symmetry, ...]
    diameters: tuple[float | None, ...]
    model_files: tuple[str | None, ...]
    model_units: tuple[float | None, ...] = ()

    @classmethod
    def from_coco(cls, ds: CocoDataset) -> CategoryTable:
        cats = [ds.categories[k] for k in sorted(ds.categories)]
        units_of = category_model_units(ds)
        units = [units_of[c.id] for c in cats]
        return cls(
            tuple(c.id for c in cats),
            tuple(c.name for c in cats),
            tuple(c.symmetry for c in cats),
            tuple(c.diameter for c in cats),
            tuple(c.model_file for c in cats),
            tuple(units),
        )

    def __post_init__(self) -> None:
        if len(self.model_units) != len(self.ids):
            object.__setattr__(self, "model_units", (None,) * len(self.ids))

    def to_dict(self) -> dict[str, Any]:
        return {
            "ids": list(self.ids),
            "names": list(self.names),
            "symmetries": [s.to_dict() for s in self.symmetries],
            "diameters": list(self.diameters),
            "model_files": list(self.model_files),
            "model_units": list(self.model_units),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CategoryTable:
        return cls(
            tuple(int(i) for i in d["ids"]),
            tuple(str(n) for n in d["names"]),
            tuple(Symmetry.from_dict(s) for s in d["symmetries"]),
            tuple(None if x is None else float(x) for x in d["diameters"]),
            tuple(d["model_files"]),
            tuple(None if u is None else float(u) for u in d.get("model_units") or ()),
        )

    def __len__(self) -> int:
        return len(self.ids)


#: ``field`` metadata of the :class:`RoiSet` arrays over ROIs (what :meth:`RoiSet.select` subsets).
PER_ROI = {"per_roi": True}


@dataclass(frozen=True)
class RoiSet:
    """ROI samples of one COCO file (arrays over ROIs ``N`` and images ``M``).

    ``boxes`` are at network-input scale (the images downsampled by ``downsample``); ``offset``
    and ``distance`` are the translation targets, ``q_apparent`` the ``R_p`` quaternion; pose
    arrays are NaN where an annotation has none (prediction-only input).
    """

    source: Path
    images_dir: Path
    downsample: float
    kind: str
    categories: CategoryTable
    cameras: tuple[CameraModel, ...]
    net_cameras: tuple[CameraModel, ...]
    image_ids: I64
    image_files: tuple[str, ...]
    image_camera: I64
    ann_ids: I64 = field(metadata=PER_ROI)
    image_row: I64 = field(metadata=PER_ROI)
    class_index: I64 = field(metadata=PER_ROI)
    boxes: F64 = field(metadata=PER_ROI)
    theta0: F64 = field(metadata=PER_ROI)
    phi0: F64 = field(metadata=PER_ROI)
    half_tan: F64 = field(metadata=PER_ROI)
    geometry: F64 = field(metadata=PER_ROI)
    offset: F64 = field(metadata=PER_ROI)
    distance: F64 = field(metadata=PER_ROI)
    q_apparent: F64 = field(metadata=PER_ROI)
    R: F64 = field(metadata=PER_ROI)
    t: F64 = field(metadata=PER_ROI)
    scores: F64 = field(metadata=PER_ROI)

    def __len__(self) -> int:
        return int(self.ann_ids.shape[0])

    @classmethod
    def per_roi_fields(cls) -> tuple[str, ...]:
        """The fields that are arrays over ROIs (declared with ``metadata=PER_ROI``)."""
        return tuple(f.name for f in fields(cls) if f.metadata.get("per_roi"))

    def select(self, idx: NDArray[np.int64]) -> RoiSet:
        """The ROIs ``idx`` (every per-ROI field subset; images, cameras and categories kept)."""
        return replace(self, **{k: getattr(self, k)[idx] for k in self.per_roi_fields()})

    def frames(self, idx: NDArray[Any] | slice | None = None) -> RoiFrames:
        sel: Any = slice(None) if idx is None else idx
        return RoiFrames(self.boxes[sel], self.theta0[sel], self.phi0[sel], self.half_tan[sel])

    def camera_of_roi(self, i: int) -> CameraModel:
        return self.net_cameras[int(self.image_camera[self.image_row[i]])]


def coco_box_to_edges(bbox: Sequence[float], downsample: float) -> F64:
    """``[x, y, w, h]`` (full resolution) to ``x0, y0, x1, y1`` pixel edges at network scale."""
    x, y, w, h = (float(v) for v in bbox)
    return np.array(
        [x / downsample - 0.5, y / downsample - 0.5, (x + w) / downsample - 0.5, (y + h) / downsample - 0.5]
    )


def net_camera(camera: CameraModel, downsample: float) -> CameraModel:
    """The camera of images downsampled by ``downsample`` (``camera.scaled(1 / downsample)``)."""
    return camera.scaled(1.0 / downsample) if downsample != 1.0 else camera


def load_network_image(path: Path, camera: CameraModel, net_cam: CameraModel) -> NDArray[np.uint8]:
    """Read an image (BGR uint8), check it against ``camera``'s size, downsample it to ``net_cam``'s."""
    img = load_image(path, expect_size=(camera.width, camera.height))
    if (net_cam.width, net_cam.height) != (camera.width, camera.height):
        return np.asarray(
            cv2.resize(img, (net_cam.width, net_cam.height), interpolation=cv2.INTER_AREA), dtype=np.uint8
        )
    return img


def _match_categories(ds: CocoDataset, categories: CategoryTable, where: str) -> dict[int, int]:
    """COCO category id -> class index of ``categories`` (matched by name)."""
    by_name = {n: i for i, n in enumerate(categories.names)}
    out: dict[int, int] = {}
    for cid, cat in ds.categories.items():
        if cat.name in by_name:
            out[cid] = by_name[cat.name]
    return out


class _ImageRows:
    """The images ROIs come from, in first-use order, each checked against its camera once."""

    def __init__(self, ds: CocoDataset, coco_path: Path, downsample: float) -> None:
        self.ds, self.coco_path = ds, coco_path
        self.cam_ids = sorted(ds.cameras)
        if not self.cam_ids:
            raise VisposeError(
                "the COCO file has no cameras", path=coco_path, key="cameras", hint="re-export with vispose export"
            )
        self.cam_index = {cid: i for i, cid in enumerate(self.cam_ids)}
        self.cameras = tuple(ds.cameras[c] for c in self.cam_ids)
        self.net_cameras = tuple(net_camera(c, downsample) for c in self.cameras)
        self.rows: dict[int, int] = {}
        self.image_ids: list[int] = []
        self.image_files: list[str] = []
        self.image_camera: list[int] = []

    def row(self, image_id: int) -> int:
        if image_id in self.rows:
            return self.rows[image_id]
        img = self.ds.images[image_id]
        cid = img.get("camera_id", self.cam_ids[0] if len(self.cam_ids) == 1 else None)
        if cid not in self.cam_index:
            raise VisposeError(
                f"image {image_id} has no camera_id",
                path=self.coco_path,
                key="images",
                hint="re-export with vispose export",
            )
        # the image's size against its camera is checked by the COCO reader (vispose.export.coco_read)
        self.rows[image_id] = len(self.image_ids)
        self.image_ids.append(image_id)
        self.image_files.append(str(img["file_name"]))
        self.image_camera.append(self.cam_index[cid])
        return self.rows[image_id]


class _Entry(NamedTuple):
    """One ROI before its targets: ``coco_index`` is its row in the annotations (-1: a detection)."""

    ann_id: int
    row: int
    class_index: int
    edges: F64
    coco_index: int
    score: float


def _too_small(edges: F64) -> bool:
    """Under one pixel at network scale."""
    return bool(edges[2] - edges[0] < 1.0 or edges[3] - edges[1] < 1.0)


def roi_passes(ann: dict[str, Any], edges: F64, min_area: float, min_fill: float) -> bool:
    """SilhoNet's ROI filter (``roi_area_thresh``, ``roi_fill_thresh`` in its training arguments):
    the box at network scale (``edges``) covers at least ``min_area`` px^2, and the visible pixels
    (COCO ``area``) fill at least ``min_fill`` of the box drawn in the annotation's pixels
    (``bbox``; a scale-free ratio). A missing ``area`` passes the fill test."""
    if (edges[2] - edges[0]) * (edges[3] - edges[1]) < min_area:
        return False
    box = ann.get("bbox")
    if min_fill <= 0 or "area" not in ann or not box:
        return True
    box_area = float(box[2]) * float(box[3])
    return box_area > 0 and float(ann["area"]) / box_area >= min_fill


def _annotation_entries(
    ds: CocoDataset,
    images: _ImageRows,
    cls_of: dict[int, int],
    cats: CategoryTable,
    *,
    downsample: float,
    roi_box: str,
    min_visib_fract: float,
    include_ignored: bool,
    min_area: float = 0.0,
    min_fill: float = 0.0,
    left_out: Counter[str] | None = None,
) -> list[_Entry]:
    """The usable annotated boxes (not ignored unless asked, visible enough, at least a pixel,
    passing :func:`roi_passes`); ``left_out`` counts the others by reason."""
    entries: list[_Entry] = []
    dropped: Counter[str] = Counter() if left_out is None else left_out
    for i, ann in enumerate(ds.annotations):
        if annotation_ignored(ann) and not include_ignored:
            dropped["ignored"] += 1
            continue
        if float(ann.get("visib_fract", 1.0)) < min_visib_fract:
            dropped[f"visib_fract below {min_visib_fract:g}"] += 1
            continue
        box = ann.get(roi_box) or ann.get("bbox")
        if box is None:
            dropped["no box"] += 1
            continue
        cid = int(ann["category_id"])
        if cid not in cls_of:
            raise VisposeError(
                f"category {ds.categories[cid].name!r} is not among the network's reference views ({', '.join(cats.names)})",
                path=images.coco_path,
                key=f"annotations[{i}].category_id",
                hint="train a network on this category, or drop its annotations",
            )
        edges = coco_box_to_edges(box, downsample)
        if _too_small(edges):
            dropped["box under a pixel at the network's scale"] += 1
            continue
        if not roi_passes(ann, edges, min_area, min_fill):
            dropped["box below min_roi_area/fill"] += 1
            continue
        entries.append(_Entry(int(ann["id"]), images.row(int(ann["image_id"])), cls_of[cid], edges, i, 1.0))
    return entries


def _detection_entries(
    rois: list[dict[str, Any]], ds: CocoDataset, images: _ImageRows, cls_of: dict[int, int], downsample: float
) -> list[_Entry]:
    """Detections (``image_id, category_id, bbox, score``) of the file's images, at least a pixel."""
    entries: list[_Entry] = []
    for i, det in enumerate(rois):
        key = f"rois[{i}]"
        try:
            iid, cid, box = int(det["image_id"]), int(det["category_id"]), det["bbox"]
        except (KeyError, TypeError, ValueError):
            raise VisposeError("a ROI needs image_id, category_id and bbox", key=key) from None
        if iid not in ds.images:
            raise VisposeError(f"unknown image_id {iid}", key=key, hint="the ROIs must belong to the annotation file")
        if cid not in cls_of:
            name = ds.categories[cid].name if cid in ds.categories else str(cid)
            raise VisposeError(f"category {name!r} is not among the network's reference views", key=key)
        edges = coco_box_to_edges(box, downsample)
        if _too_small(edges):
            continue
        entries.append(
            _Entry(int(det.get("id", -1 - i)), images.row(iid), cls_of[cid], edges, -1, float(det.get("score", 1.0)))
        )
    return entries


def _roi_targets(
    entries: list[_Entry], ds: CocoDataset, net_cams: tuple[CameraModel, ...], img_cam: I64, kind: str
) -> dict[str, F64]:
    """Per ROI: its frame (``theta0, phi0, half_tan``), ``geometry``, and where the annotation has
    a pose, ``R``, ``t`` and the targets ``offset``, ``distance``, ``q_apparent`` (NaN elsewhere)."""
    n = len(entries)
    boxes = np.array([e.edges for e in entries]).reshape(n, 4)
    rows = np.array([e.row for e in entries], dtype=np.int64)
    coco_index = np.array([e.coco_index for e in entries], dtype=np.int64)
    out = {
        "theta0": np.zeros(n),
        "phi0": np.zeros(n),
        "half_tan": np.ones((n, 2)),
        "geometry": np.zeros((n, 4)),
        "offset": np.full((n, 2), np.nan),
        "distance": np.full(n, np.nan),
        "q_apparent": np.full((n, 4), np.nan),
        "R": np.full((n, 3, 3), np.nan),
        "t": np.full((n, 3), np.nan),
    }
    for ci, cam in enumerate(net_cams):
        sel = np.nonzero(img_cam[rows] == ci)[0] if n else np.zeros(0, dtype=np.int64)
        if sel.size == 0:
            continue
        fr = roi_frames(boxes[sel], cam)
        out["theta0"][sel], out["phi0"][sel], out["half_tan"][sel] = fr.theta0, fr.phi0, fr.half_tan
        out["geometry"][sel] = roi_geometry(kind, fr, cam)
        posed = sel[(coco_index[sel] >= 0) & ds.has_pose[np.maximum(coco_index[sel], 0)]]
        if posed.size:
            Rk = ds.R[coco_index[posed]]
            tk = ds.t[coco_index[posed]]
            out["R"][posed], out["t"][posed] = Rk, tk
            sub = RoiFrames(boxes[posed], out["theta0"][posed], out["phi0"][posed], out["half_tan"][posed])
            out["offset"][posed] = offsets_from_translation(kind, tk, sub, cam)
            out["distance"][posed] = np.linalg.norm(tk, axis=1)
            Rp = np.stack([spherical.apparent_rotation(Rk[j], tk[j]) for j in range(len(posed))])
            out["q_apparent"][posed] = matrix_to_quat(Rp)
    return out


def load_roi_set(
    coco_path: str | Path,
    images_dir: str | Path,
    *,
    downsample: float,
    base_variant: str,
    roi_box: str = "bbox",
    min_visib_fract: float = 0.0,
    min_roi_area: float = 0.0,
    min_roi_fill: float = 0.0,
    categories: CategoryTable | None = None,
    require_poses: bool = True,
    include_ignored: bool = False,
    rois: list[dict[str, Any]] | None = None,
    left_out: Counter[str] | None = None,
) -> RoiSet:
    """ROI samples of the COCO export ``coco_path`` with images under ``images_dir``.

    ``categories``: the class order of a trained network (default: this file's categories); an
    annotation of a category it lacks is an error naming the category. ``rois``: detections
    (``image_id, category_id, bbox, score``) to use instead of the annotated boxes.
    ``min_visib_fract``, ``min_roi_area``, ``min_roi_fill``: the training ROI filters (:func:`roi_passes`).
    ``left_out``: counts the annotations not taken, by reason (annotated boxes only).
    """
    coco_path = Path(coco_path)
    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise VisposeError(
            "image folder not found",
            path=images_dir,
            hint="--images is the folder the file_name entries are relative to",
        )
    ds = load_coco(coco_path, require_poses=require_poses and rois is None)
    cats = categories if categories is not None else CategoryTable.from_coco(ds)
    cls_of = _match_categories(ds, cats, str(coco_path))
    kind = frame_kind(base_variant)
    images = _ImageRows(ds, coco_path, downsample)
    if rois is None:
        entries = _annotation_entries(
            ds,
            images,
            cls_of,
            cats,
            downsample=downsample,
            roi_box=roi_box,
            min_visib_fract=min_visib_fract,
            include_ignored=include_ignored,
            min_area=min_roi_area,
            min_fill=min_roi_fill,
            left_out=left_out,
        )
    else:
        entries = _detection_entries(rois, ds, images, cls_of, downsample)
    img_cam = np.array(images.image_camera, dtype=np.int64)
    return RoiSet(
        source=coco_path,
        images_dir=images_dir,
        downsample=float(downsample),
        kind=kind,
        categories=cats,
        cameras=images.cameras,
        net_cameras=images.net_cameras,
        image_ids=np.array(images.image_ids, dtype=np.int64),
        image_files=tuple(images.image_files),
        image_camera=img_cam,
        ann_ids=np.array([e.ann_id for e in entries], dtype=np.int64),
        image_row=np.array([e.row for e in entries], dtype=np.int64),
        class_index=np.array([e.class_index for e in entries], dtype=np.int64),
        boxes=np.array([e.edges for e in entries]).reshape(len(entries), 4),
        scores=np.array([e.score for e in entries]),
        **_roi_targets(entries, ds, images.net_cameras, img_cam, kind),
    )


__all__ = [
    "CategoryTable",
    "RoiSet",
    "coco_box_to_edges",
    "load_network_image",
    "load_roi_set",
    "net_camera",
    "roi_passes",
]
