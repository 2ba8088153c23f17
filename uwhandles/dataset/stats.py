"""Dataset statistics per sequence and per category (``uwhandles stats``).

Per annotation (:func:`annotation_table`): distance ``|t|`` from the camera (metres), the
off-axis angle of the object centre ``theta = angle(t, z axis)`` (the ray the fisheye model
images it on; radians), its azimuth about the optical axis, the box size ``sqrt(w h)`` (pixels),
the visible fraction, and the apparent viewpoint: the unit direction from the object to the
camera in the object frame, ``-R^T t / |t|`` (equal for the fisheye and the virtual
perspective camera, since ``R_p = R_adj R`` and ``R_adj t = |t| z``).

Viewpoint coverage is the share of ``VIEW_BINS`` equal-area cells of the viewing sphere (bands
uniform in the object-frame ``y`` component times azimuth sectors) that hold at least one
non-ignored view; it is not reduced by the object's symmetries.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from vispose.errors import VisposeError
from vispose.export.coco import annotation_ignored
from vispose.export.coco_read import CocoDataset
from vispose.typing import F64

VIEW_BANDS = 10
VIEW_SECTORS = 20
VIEW_BINS = VIEW_BANDS * VIEW_SECTORS


@dataclass(frozen=True)
class AnnotationTable:
    """Columns over the dataset's posed annotations (``row`` indexes ``ds.annotations``)."""

    row: NDArray[np.int64]
    annotation_id: NDArray[np.int64]
    image_id: NDArray[np.int64]
    instance_id: NDArray[np.int64]
    sequence: NDArray[np.str_]
    category: NDArray[np.str_]
    ignore: NDArray[np.bool_]
    visib_fract: F64
    distance: F64
    off_axis: F64
    azimuth: F64
    box_w: F64
    box_h: F64
    view_obj: F64

    @property
    def box_size(self) -> F64:
        return np.sqrt(np.maximum(self.box_w, 0) * np.maximum(self.box_h, 0))


def check_countable(ds: CocoDataset) -> None:
    """Refuse (one line) a dataset with no image or no annotation: its statistics would be a
    table of zeros and dashes, and an exit status that says all went well."""
    if not ds.images:
        raise VisposeError("the COCO file holds no images: there is nothing to count", path=ds.where)
    if not ds.annotations:
        raise VisposeError(
            f"the COCO file holds {len(ds.images)} images but no annotation: there is nothing to count",
            path=ds.where,
            hint="export a project with its objects placed",
        )


def annotation_table(ds: CocoDataset) -> AnnotationTable:
    """Per-annotation geometry of every posed annotation of ``ds`` (module docstring)."""
    rows = np.nonzero(ds.has_pose)[0]
    anns = [ds.annotations[r] for r in rows]
    t = ds.t[rows]
    R = ds.R[rows]
    dist = np.linalg.norm(t, axis=1)
    off_axis = np.arctan2(np.hypot(t[:, 0], t[:, 1]), t[:, 2])
    azimuth = np.arctan2(t[:, 1], t[:, 0])
    safe = np.where(dist > 0, dist, 1.0)[:, None]
    view = -np.einsum("nji,nj->ni", R, t) / safe
    bbox = np.array([a.get("bbox") or [np.nan] * 4 for a in anns], dtype=np.float64).reshape(-1, 4)
    vis = np.array([a.get("visib_fract", np.nan) for a in anns], dtype=np.float64)
    return AnnotationTable(
        row=rows.astype(np.int64),
        annotation_id=np.array([a["id"] for a in anns], dtype=np.int64),
        image_id=np.array([a["image_id"] for a in anns], dtype=np.int64),
        instance_id=np.array([a.get("instance_id", -1) for a in anns], dtype=np.int64),
        sequence=np.array([ds.sequence_of(a["image_id"]) for a in anns], dtype=np.str_),
        category=np.array([ds.categories[a["category_id"]].name for a in anns], dtype=np.str_),
        ignore=np.array([annotation_ignored(a) for a in anns], dtype=bool),
        visib_fract=vis,
        distance=dist,
        off_axis=off_axis,
        azimuth=azimuth,
        box_w=bbox[:, 2],
        box_h=bbox[:, 3],
        view_obj=view,
    )


def view_bins(view_obj: F64) -> NDArray[np.int64]:
    """Equal-area cell index (0..VIEW_BINS-1) of unit viewing directions ``(N, 3)``."""
    y = np.clip(view_obj[:, 1], -1.0, 1.0)
    band = np.minimum(((y + 1.0) / 2.0 * VIEW_BANDS).astype(np.int64), VIEW_BANDS - 1)
    az = np.arctan2(view_obj[:, 0], view_obj[:, 2])
    sector = np.minimum(((az + np.pi) / (2 * np.pi) * VIEW_SECTORS).astype(np.int64), VIEW_SECTORS - 1)
    return band * VIEW_SECTORS + sector


def _stats(x: F64) -> dict[str, float | None]:
    f = x[np.isfinite(x)]
    if f.size == 0:
        return {"min": None, "mean": None, "median": None, "max": None}
    return {"min": float(f.min()), "mean": float(f.mean()), "median": float(np.median(f)), "max": float(f.max())}


def _group(tab: AnnotationTable, sel: NDArray[np.bool_], n_images: int) -> dict[str, Any]:
    use = sel & ~tab.ignore
    return {
        "images": n_images,
        "annotations": int(np.count_nonzero(sel)),
        "ignored": int(np.count_nonzero(sel & tab.ignore)),
        "visib_fract": _stats(tab.visib_fract[use]),
        "distance_m": _stats(tab.distance[use]),
        "off_axis_deg": _stats(np.degrees(tab.off_axis[use])),
        "box_size_px": _stats(tab.box_size[use]),
        "box_w_px": _stats(tab.box_w[use]),
        "box_h_px": _stats(tab.box_h[use]),
        "viewpoint_coverage_pct": 100.0 * len(np.unique(view_bins(tab.view_obj[use]))) / VIEW_BINS
        if use.any()
        else 0.0,
    }


def dataset_stats(ds: CocoDataset, tab: AnnotationTable | None = None) -> dict[str, Any]:
    """``{"sequences": {name: group}, "categories": {name: group}, "total": group, ...}``.

    A group holds image and annotation counts (``ignored`` among them) and min/mean/median/max
    of visible fraction, distance, off-axis angle (degrees) and box size over the non-ignored
    annotations, plus the viewpoint coverage (percent). ``images`` of a sequence counts all its
    images; of a category, the images showing it.
    """
    tab = annotation_table(ds) if tab is None else tab
    seq_images: dict[str, int] = {}
    for iid in ds.images:
        s = ds.sequence_of(iid)
        seq_images[s] = seq_images.get(s, 0) + 1
    seqs = {s: _group(tab, tab.sequence == s, n) for s, n in seq_images.items()}
    cats = {}
    for cid in sorted(ds.categories):
        name = ds.categories[cid].name
        sel = tab.category == name
        cats[name] = _group(tab, sel, len(np.unique(tab.image_id[sel])))
    cam_fov = {str(cid): float(np.degrees(c.max_angle)) for cid, c in ds.cameras.items()}
    return {
        "sequences": seqs,
        "categories": cats,
        "total": _group(tab, np.ones(len(tab.row), dtype=bool), len(ds.images)),
        "camera_max_angle_deg": cam_fov,
        "posed_annotations": int(len(tab.row)),
        "unposed_annotations": int(len(ds.annotations) - len(tab.row)),
    }


def _f(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def stats_markdown(stats: dict[str, Any]) -> str:
    """Markdown tables: per sequence, per category, with a total row."""
    head = (
        "| {k} | images | annotations | ignored | visible (mean) | distance m (min/mean/max) "
        "| off-axis ° (mean/max) | box px (min/median/max) | viewpoints % |"
    )
    sep = "|:---|" + "---:|" * 8

    def row(name: str, g: dict[str, Any]) -> str:
        d, o, b = g["distance_m"], g["off_axis_deg"], g["box_size_px"]
        return (
            f"| {name} | {g['images']} | {g['annotations']} | {g['ignored']} | {_f(g['visib_fract']['mean'])} "
            f"| {_f(d['min'])} / {_f(d['mean'])} / {_f(d['max'])} | {_f(o['mean'], 1)} / {_f(o['max'], 1)} "
            f"| {_f(b['min'], 0)} / {_f(b['median'], 0)} / {_f(b['max'], 0)} | {_f(g['viewpoint_coverage_pct'], 1)} |"
        )

    out: list[str] = []
    for key, title in (("sequences", "sequence"), ("categories", "category")):
        out += [f"**Per {title}**", "", head.format(k=title), sep]
        out += [row(n or "(none)", g) for n, g in stats[key].items()]
        out += [row("**total**", stats["total"]), ""]
    if stats.get("unposed_annotations"):
        out.append(f"{stats['unposed_annotations']} annotations without a pose are not in the geometry columns.")
    return "\n".join(out) + "\n"


def iter_groups(stats: dict[str, Any]) -> Iterable[tuple[str, str, dict[str, Any]]]:
    """``(kind, name, group)`` over sequences then categories."""
    for kind in ("sequences", "categories"):
        for name, g in stats[kind].items():
            yield kind, name, g


__all__ = [
    "VIEW_BINS",
    "AnnotationTable",
    "annotation_table",
    "check_countable",
    "dataset_stats",
    "iter_groups",
    "stats_markdown",
    "view_bins",
]
