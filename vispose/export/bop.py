"""BOP layout of an export (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md).

::

    DIR/camera.json                      intrinsics + ``cam_model`` (the fisheye model)
    DIR/models/obj_NNNNNN.ply            one per category, millimetres
    DIR/models/models_info.json          diameter, extent, symmetries (mm)
    DIR/train/000000/scene_camera.json   per image: cam_K, cam_R_w2c, cam_t_w2c (mm), cam_model
    DIR/train/000000/scene_gt.json       per image: obj_id, instance_id, cam_R_m2c, cam_t_m2c (mm)
    DIR/train/000000/scene_gt_info.json  bbox_obj, bbox_visib, px_count_*, visib_fract
    DIR/train/000000/mask/, mask_visib/  {im_id:06d}_{gt_id:06d}.png
    DIR/train/000000/rgb/                {im_id:06d}.<ext>: relative links to the images

``im_id`` is the frame index; ``obj_id`` the category id (instances of one model share it).
BOP has no fisheye model: ``cam_K`` holds fx, fy, cx, cy and ``cam_model`` the full camera
(``camera.to_dict()``), which consumers must project with.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.export.workers import FrameResult
from vispose.progress import say
from vispose.transforms import invert_T

SPLIT = "train"
SCENE_ID = 0
MM = 1000.0


def scene_dir_name() -> str:
    return f"{SPLIT}/{SCENE_ID:06d}"


def prepare_bop(root: Path | None) -> Path | None:
    """Create the folder tree under the staged BOP root; returns the scene folder."""
    if root is None:
        return None
    scene = root / scene_dir_name()
    for sub in ("mask", "mask_visib", "rgb"):
        (scene / sub).mkdir(parents=True, exist_ok=True)
    (root / "models").mkdir(parents=True, exist_ok=True)
    return scene


def _dump(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n", encoding="utf-8")


def _f(a: Any) -> list[float]:
    return [float(v) for v in np.asarray(a, dtype=np.float64).ravel()]


def _box(b: tuple[int, int, int, int] | None) -> list[int]:
    return [-1, -1, -1, -1] if b is None else [int(v) for v in b]


def write_models(models_dir: Path, infos: dict[int, Any]) -> None:
    """``obj_NNNNNN.ply`` (binary PLY, mm, geometry only) and ``models_info.json``."""
    import trimesh

    from vispose.models import mesh_diameter

    info_json: dict[str, Any] = {}
    for cid in sorted(infos):
        info = infos[cid]
        mesh = info.load_mesh()
        vertices_mm = np.asarray(mesh.vertices, dtype=np.float64) * MM
        plain = trimesh.Trimesh(vertices=vertices_mm, faces=np.asarray(mesh.faces), process=False)
        data = plain.export(file_type="ply", encoding="binary")
        if not isinstance(data, bytes):
            raise VisposeError("cannot encode the model as PLY", path=info.path)
        (models_dir / f"obj_{cid:06d}.ply").write_bytes(data)
        lo, hi = vertices_mm.min(axis=0), vertices_mm.max(axis=0)
        entry: dict[str, Any] = {
            "diameter": float(info.diameter if info.diameter is not None else mesh_diameter(mesh)) * MM,
            "min_x": float(lo[0]),
            "min_y": float(lo[1]),
            "min_z": float(lo[2]),
            "size_x": float(hi[0] - lo[0]),
            "size_y": float(hi[1] - lo[1]),
            "size_z": float(hi[2] - lo[2]),
        }
        discrete = []
        for R in info.symmetry.discrete:
            R = np.asarray(R, dtype=np.float64)
            if np.allclose(R, np.eye(3), atol=1e-9):
                continue  # BOP lists only the non-identity transforms
            T = np.eye(4)
            T[:3, :3] = R
            discrete.append(_f(T))
        if discrete:
            entry["symmetries_discrete"] = discrete
        continuous = [{"axis": _f(a), "offset": [0.0, 0.0, 0.0]} for a in info.symmetry.continuous]
        if continuous:
            entry["symmetries_continuous"] = continuous
        info_json[str(cid)] = entry
    _dump(models_dir / "models_info.json", info_json)


def write_bop(
    root: Path,
    scene: Path,
    final_root: Path,
    opened: Any,
    results: Sequence[FrameResult],
    infos: dict[int, Any],
) -> None:
    """Write the BOP JSON files, models and image links (masks were written by the workers).

    Links are relative to where the folder will be once committed (``final_root``).
    """
    camera = opened.camera
    cam_model = camera.to_dict()
    K = _f(camera.K)
    scene_camera: dict[str, Any] = {}
    scene_gt: dict[str, Any] = {}
    scene_gt_info: dict[str, Any] = {}
    final_rgb = (final_root / scene_dir_name() / "rgb").absolute()
    links_failed = 0
    for res in results:
        key = str(res.frame_index)
        cam_T_world = invert_T(res.world_T_cam)
        scene_camera[key] = {
            "cam_K": K,
            "depth_scale": 1.0,
            "cam_R_w2c": _f(cam_T_world[:3, :3]),
            "cam_t_w2c": _f(cam_T_world[:3, 3] * MM),
            "cam_model": cam_model,
            "image_file": res.file_name,
        }
        gts, gt_infos = [], []
        for rec in res.records:
            gts.append(
                {
                    "obj_id": rec.category_id,
                    "instance_id": rec.instance_id,
                    "cam_R_m2c": _f(rec.cam_T_obj[:3, :3]),
                    "cam_t_m2c": _f(rec.cam_T_obj[:3, 3] * MM),
                }
            )
            gt_infos.append(
                {
                    "bbox_obj": _box(rec.bbox_obj),
                    "bbox_visib": _box(rec.bbox_visib),
                    "px_count_all": rec.px_count_all,
                    "px_count_valid": rec.px_count_all,
                    "px_count_visib": rec.px_count_visib,
                    "visib_fract": rec.visib_fract,
                }
            )
        scene_gt[key] = gts
        scene_gt_info[key] = gt_infos
        src = opened.sequence.path(res.frame_index).absolute()
        link = scene / "rgb" / f"{res.frame_index:06d}{src.suffix.lower()}"
        try:
            os.symlink(os.path.relpath(src, final_rgb), link)
        except OSError:
            links_failed += 1
    if links_failed:
        say(f"warning: {links_failed} image links in {final_rgb} could not be made (file system without symlinks?)")
    _dump(scene / "scene_camera.json", scene_camera)
    _dump(scene / "scene_gt.json", scene_gt)
    _dump(scene / "scene_gt_info.json", scene_gt_info)
    _dump(
        root / "camera.json",
        {
            "width": camera.width,
            "height": camera.height,
            "fx": camera.fx,
            "fy": camera.fy,
            "cx": camera.cx,
            "cy": camera.cy,
            "depth_scale": 1.0,
            "cam_model": cam_model,
        },
    )
    try:
        write_models(root / "models", infos)
    except VisposeError:
        raise
    except Exception as exc:
        raise VisposeError(f"cannot write BOP models: {exc}", path=root / "models") from None
