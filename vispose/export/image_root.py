"""Where a COCO file's images and meshes are: the image-root rule of every reader and writer of
COCO files (``info.image_root``, relative to the file's folder, held inside it unless
``--allow-outside``), and the rebasing of relative paths when a file is written elsewhere
(``uwhandles merge``, ``split``, ``crops``). :mod:`vispose.export.coco` re-exports these names.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from vispose.errors import VisposeError


def recorded_image_root_or(coco_path: str | Path, default: Path, *, allow_outside: bool = False) -> Path:
    """:func:`recorded_image_root`, or ``default`` when the file records no ``image_root`` at all.
    A recorded root that breaks the root rule (or holds a NUL) is still an error: falling back
    there would read another folder's frames without a word."""
    from vispose.io_utils import load_json

    data = load_json(coco_path, "COCO file")
    info = data.get("info") if isinstance(data, dict) else None
    root = info.get("image_root") if isinstance(info, dict) else None
    if not isinstance(root, str) or not root:
        return default
    return recorded_image_root(coco_path, info, allow_outside=allow_outside)


def recorded_image_root(coco_path: str | Path, info: Any = None, *, allow_outside: bool = False) -> Path:
    """The image folder a COCO file records: ``info.image_root``, relative to the file's folder
    (as :func:`vispose.export.coco.export_coco`, ``uwhandles merge``, ``split`` and ``crops`` write it). ``info``:
    the file's parsed ``info`` (read from ``coco_path`` when not given). The root rule: no
    ``..``, absolute path or symlink out of the file's folder unless ``allow_outside`` (the
    CLIs' ``--allow-outside``)."""
    from vispose.io_utils import load_json, resolve_inside

    if info is None:
        data = load_json(coco_path, "COCO file")
        info = data.get("info") if isinstance(data, dict) else None
    root = info.get("image_root") if isinstance(info, dict) else None
    if not isinstance(root, str) or not root:
        raise VisposeError(
            "the COCO file records no info.image_root, so its images cannot be found",
            path=coco_path,
            hint="pass --images DIR (the folder its file_name entries are relative to)",
        )
    if "\x00" in root:
        raise VisposeError(
            "info.image_root contains a NUL character, which no folder name holds",
            path=coco_path,
            hint="write the image folder there, or pass --images DIR",
        )
    p = Path(root)
    folder = Path(coco_path).absolute().parent
    if not allow_outside:
        try:
            resolve_inside(folder, root, what="info.image_root")
        except VisposeError as exc:
            raise VisposeError(
                exc.message,
                path=coco_path,
                hint="pass --images DIR, or --allow-outside if you trust this file",
            ) from None
    return p if p.is_absolute() else folder / p


def rebase_image_root(info: Any, src_path: str | Path, dst_dir: str | Path, *, allow_outside: bool = False) -> Any:
    """``info`` of a COCO file read from ``src_path`` and about to be written into folder
    ``dst_dir``: a copy whose ``image_root`` names the same folder from there (unchanged when
    it records none)."""
    if not isinstance(info, dict) or not isinstance(info.get("image_root"), str) or not info["image_root"]:
        return info
    root = recorded_image_root(src_path, info, allow_outside=allow_outside)
    return {**info, "image_root": relpath_posix(root, Path(dst_dir).absolute())}


def rebase_model_files(categories: Any, src_path: str | Path, dst_dir: str | Path) -> Any:
    """``categories`` of a COCO file read from ``src_path`` and about to be written into folder
    ``dst_dir``: a copy whose relative ``model_file`` entries (relative to the file's folder, as
    :func:`vispose.export.coco.export_coco` writes them) name the same files from there; absolute ones unchanged."""
    if not isinstance(categories, list):
        return categories
    src = Path(src_path).absolute().parent
    out = []
    for c in categories:
        mf = c.get("model_file") if isinstance(c, dict) else None
        if isinstance(mf, str) and mf and "\x00" not in mf and not Path(mf).is_absolute():
            c = {**c, "model_file": relpath_posix(src / mf, Path(dst_dir).absolute())}
        out.append(c)
    return out


def image_root_note(out_path: str | Path, info: Any) -> str | None:
    """The line to print when the ``info.image_root`` about to be written at ``out_path`` leaves
    its folder (``None``: it does not): the commands that read the file will need ``--images``
    or ``--allow-outside`` (:func:`recorded_image_root`)."""
    root = info.get("image_root") if isinstance(info, dict) else None
    if not isinstance(root, str) or not root:
        return None
    try:
        recorded_image_root(out_path, info)
    except VisposeError:
        return (
            f"note: {out_path} records image_root {root!r}, outside its folder: the commands that read it "
            "need --images DIR or --allow-outside (write it at or above the images' folder to avoid that)"
        )
    return None


def images_dir_for(
    images: str | Path | None, coco_path: str | Path, info: Any = None, *, allow_outside: bool = False
) -> Path:
    """``--images`` if given, else the folder the COCO file records (:func:`recorded_image_root`,
    held to the file's folder unless ``allow_outside``)."""
    return Path(images) if images is not None else recorded_image_root(coco_path, info, allow_outside=allow_outside)


def relpath_posix(path: Path, start: Path) -> str:
    try:
        return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()
    except ValueError:
        return path.resolve().as_posix()


__all__ = [
    "image_root_note",
    "images_dir_for",
    "rebase_image_root",
    "rebase_model_files",
    "recorded_image_root",
    "recorded_image_root_or",
    "relpath_posix",
]
