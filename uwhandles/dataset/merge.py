"""Merging COCO exports and splitting them by sequence (the paper: 25 train, 1 val, 2 test).

Merge gives every image, annotation and camera a new unique id, shares categories by name
(their symmetries must agree), and keeps each image's ``sequence`` (an image without one gets
its source file's stem). Every ``file_name`` is rewritten relative to the deepest folder
holding all the sources' image folders (their ``info.image_root``), which the merged file
records as its own ``image_root``: with ``seq01/images`` and ``seq02/images`` the names become
``seq01/images/000000.png`` and so on, unique and resolvable. Two sources with a sequence of the
same name are an error unless ``rename``: then the later one becomes ``NAME_2`` (``_3``, ...).
Each category's ``model_file`` is rewritten relative to the merged file's folder.

Split keeps the ids of its input, so predictions made on a split can be evaluated against it
or against the merged file; it rewrites ``image_root`` and the ``model_file`` entries for the
folder it writes to.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vispose import __version__
from vispose.errors import VisposeError
from vispose.export.coco import rebase_image_root, rebase_model_files, recorded_image_root, relpath_posix
from vispose.export.coco_read import CocoDataset


def _same_symmetry(a: Any, b: Any) -> bool:
    if len(a.discrete) != len(b.discrete) or len(a.continuous) != len(b.continuous):
        return False
    disc = all(any(np.allclose(x, y, atol=1e-6) for y in b.discrete) for x in a.discrete)
    cont = all(any(abs(abs(float(np.dot(x, y))) - 1) < 1e-6 for y in b.continuous) for x in a.continuous)
    return disc and cont


@dataclass
class MergeResult:
    """The merged COCO dict and what the merge changed (``notes``: one line per rename)."""

    data: dict[str, Any]
    notes: list[str] = field(default_factory=list)


def _source_image_dir(ds: CocoDataset, allow_outside: bool = False) -> Path | None:
    """The absolute image folder ``ds`` records, or None (no file path or no ``image_root``);
    below the file's folder unless ``allow_outside``."""
    if ds.path is None or not isinstance(ds.info.get("image_root"), str) or not ds.info["image_root"]:
        return None
    return recorded_image_root(ds.path, ds.info, allow_outside=allow_outside).resolve()


def _common_image_dir(
    datasets: Sequence[CocoDataset], image_dirs: list[Path | None], out_path: str | Path | None
) -> Path | None:
    """The folder holding every source's images (None when a source records none and there is
    no ``out_path``, see :func:`merge_coco`)."""
    if all(d is not None for d in image_dirs):
        try:
            return Path(os.path.commonpath([str(d) for d in image_dirs]))
        except ValueError:  # different drives
            raise VisposeError(
                "the sources' image folders share no common folder (different drives?)", path=datasets[0].where
            ) from None
    if out_path is not None:
        bad = datasets[[d is None for d in image_dirs].index(True)]
        raise VisposeError(
            "records no info.image_root, so the merged file could not say where its images are",
            path=bad.where,
            hint="re-export it with vispose export (or add info.image_root: the image folder relative to the file)",
        )
    return None


def _merge_categories(
    ds: CocoDataset, categories: list[dict[str, Any]], cat_by_name: dict[str, tuple[int, Any, str]], out_dir: Path
) -> dict[int, int]:
    """Add ``ds``'s categories to the merged ones (shared by name, same symmetries; each
    ``model_file`` relative to ``out_dir``, where the merged file goes); old id -> new id."""
    cat_map: dict[int, int] = {}
    raws = rebase_model_files(list(ds.raw_categories), ds.path, out_dir) if ds.path is not None else ds.raw_categories
    for raw, cat in zip(raws, ds.categories.values()):
        if cat.name in cat_by_name:
            new_id, sym, first = cat_by_name[cat.name]
            if not _same_symmetry(sym, cat.symmetry):
                raise VisposeError(
                    f"category {cat.name!r} has different symmetries here and in {first}",
                    path=ds.where,
                    key="categories",
                    hint="export both with the same models registry",
                )
        else:
            new_id = len(categories) + 1
            categories.append({**copy.deepcopy(raw), "id": new_id})
            cat_by_name[cat.name] = (new_id, cat.symmetry, ds.where)
        cat_map[cat.id] = new_id
    return cat_map


def _merge_cameras(ds: CocoDataset, cameras: list[dict[str, Any]]) -> dict[int, int]:
    """Add ``ds``'s cameras to the merged ones (equal entries shared); old id -> new id."""
    cam_map: dict[int, int] = {}
    for raw in ds.raw_cameras:
        body = {k: v for k, v in raw.items() if k != "id"}
        match = next((c["id"] for c in cameras if {k: v for k, v in c.items() if k != "id"} == body), None)
        if match is None:
            match = len(cameras) + 1
            cameras.append({"id": match, **copy.deepcopy(body)})
        cam_map[int(raw["id"])] = match
    return cam_map


def _sequence_names(ds: CocoDataset, seq_owner: dict[str, str], rename: bool, notes: list[str]) -> dict[str, str]:
    """``ds``'s sequence names in the merged file (a taken name is an error, or with ``rename``
    becomes NAME_2, ... with a note); records the new names in ``seq_owner``."""
    src = ds.where
    stem = Path(src).stem
    renamed: dict[str, str] = {}
    for name in dict.fromkeys(str(img.get("sequence") or stem) for img in ds.images.values()):
        if name not in seq_owner:
            renamed[name] = name
        else:
            if not rename:
                raise VisposeError(
                    f"sequence {name!r} is also in {seq_owner[name]}",
                    path=src,
                    hint="pass --rename to give the later one a new name (NAME_2), or merge each export once",
                )
            n = 2
            while f"{name}_{n}" in seq_owner or any(f"{name}_{n}" == v for v in renamed.values()):
                n += 1
            renamed[name] = f"{name}_{n}"
            notes.append(
                f"sequence {name!r} of {src} renamed to {renamed[name]!r} (the name is taken by {seq_owner[name]})"
            )
    for new_name in renamed.values():
        seq_owner[new_name] = src
    return renamed


def merge_coco(
    datasets: Sequence[CocoDataset],
    out_path: str | Path | None = None,
    *,
    rename: bool = False,
    allow_outside: bool = False,
) -> MergeResult:
    """One COCO dict from several validated exports, to be written at ``out_path`` (module
    docstring); ``rename``: give a sequence whose name an earlier source already used a new one;
    ``allow_outside``: accept a source whose ``image_root`` leaves its folder (else refused).

    Without ``out_path`` (an in-memory merge, e.g. for statistics over several files) a source
    that records no ``image_root`` is accepted: its names become ``<sequence>/<file_name>`` and
    the result records no ``image_root``. With ``out_path`` every source must record one.
    """
    if not datasets:
        raise VisposeError("nothing to merge", hint="give at least one COCO file")
    image_dirs = [_source_image_dir(ds, allow_outside) for ds in datasets]
    common = _common_image_dir(datasets, image_dirs, out_path)
    categories: list[dict[str, Any]] = []
    cat_by_name: dict[str, tuple[int, Any, str]] = {}
    cameras: list[dict[str, Any]] = []
    images: list[dict[str, Any]] = []
    annotations: list[dict[str, Any]] = []
    seen_files: dict[str, str] = {}
    seq_owner: dict[str, str] = {}  # sequence name in the merged file -> source
    notes: list[str] = []
    for ds, image_dir in zip(datasets, image_dirs):
        src = ds.where
        out_dir = Path(out_path).absolute().parent if out_path is not None else Path.cwd()
        cat_map = _merge_categories(ds, categories, cat_by_name, out_dir)
        cam_map = _merge_cameras(ds, cameras)
        stem = Path(src).stem
        renamed = _sequence_names(ds, seq_owner, rename, notes)
        img_map: dict[int, int] = {}
        for iid, img in ds.images.items():
            new = copy.deepcopy(img)
            new["id"] = len(images) + 1
            new["sequence"] = renamed[str(img.get("sequence") or stem)]
            if img.get("camera_id") is not None:
                new["camera_id"] = cam_map[img["camera_id"]]
            if common is not None and image_dir is not None:
                file_name = relpath_posix(image_dir / str(img["file_name"]), common)
            else:
                file_name = f"{new['sequence']}/{img['file_name']}"
            if file_name in seen_files:
                raise VisposeError(
                    f"image {file_name!r} is also in {seen_files[file_name]}",
                    path=src,
                    hint="merge each export once",
                )
            seen_files[file_name] = src
            new["file_name"] = file_name
            img_map[iid] = new["id"]
            images.append(new)
        for ann in ds.annotations:
            new = copy.deepcopy(ann)
            new["id"] = len(annotations) + 1
            new["image_id"] = img_map[ann["image_id"]]
            new["category_id"] = cat_map[ann["category_id"]]
            annotations.append(new)
    info: dict[str, Any] = {
        "description": "merged by uwhandles merge",
        "tool": f"uwhandles merge {__version__}",
        "sources": [d.where for d in datasets],
    }
    if common is not None:
        out_dir = Path(out_path).absolute().parent if out_path is not None else Path.cwd()
        info["image_root"] = relpath_posix(common, out_dir)
    if notes:
        info["renamed"] = notes
    data = {"info": info, "images": images, "cameras": cameras, "annotations": annotations, "categories": categories}
    return MergeResult(data, notes)


def sequences_of(ds: CocoDataset) -> dict[str, int]:
    """Sequence name -> number of images, in first-appearance order."""
    out: dict[str, int] = {}
    for iid in ds.images:
        s = ds.sequence_of(iid)
        out[s] = out.get(s, 0) + 1
    return out


def split_by_sequence(
    ds: CocoDataset,
    splits: Mapping[str, Sequence[str]],
    out_dir: str | Path | None = None,
    *,
    allow_outside: bool = False,
) -> dict[str, dict[str, Any]]:
    """``{split name: COCO dict}`` with the images of the listed sequences (ids kept), their
    ``info.image_root`` relative to ``out_dir`` (where they will be written; default: beside
    ``ds``).

    A sequence name not in ``ds`` or listed in two splits is a :class:`VisposeError`.
    """
    known = sequences_of(ds)
    owner: dict[str, str] = {}
    for split, names in splits.items():
        for name in names:
            if name not in known:
                raise VisposeError(
                    f"{split}: unknown sequence {name!r}",
                    path=ds.where,
                    hint=f"sequences: {', '.join(known) or 'none'}",
                )
            if name in owner:
                raise VisposeError(f"sequence {name!r} is in both {owner[name]} and {split}", path=ds.where)
            owner[name] = split
    info = dict(ds.info)
    categories = list(ds.raw_categories)
    if ds.path is not None:
        dst = Path(out_dir) if out_dir is not None else ds.path.parent
        info = rebase_image_root(info, ds.path, dst, allow_outside=allow_outside)
        categories = rebase_model_files(categories, ds.path, dst)
    out: dict[str, dict[str, Any]] = {}
    for split, names in splits.items():
        wanted = set(names)
        imgs = [img for iid, img in ds.images.items() if ds.sequence_of(iid) in wanted]
        ids = {img["id"] for img in imgs}
        cam_ids = {img.get("camera_id") for img in imgs}
        out[split] = {
            "info": {**info, "split": split, "sequences": list(names)},
            "images": copy.deepcopy(imgs),
            "cameras": [copy.deepcopy(c) for c in ds.raw_cameras if c.get("id") in cam_ids],
            "annotations": [copy.deepcopy(a) for a in ds.annotations if a["image_id"] in ids],
            "categories": copy.deepcopy(categories),
        }
    return out


__all__ = ["MergeResult", "merge_coco", "sequences_of", "split_by_sequence"]
