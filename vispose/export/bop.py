"""BOP layout of an export (https://github.com/thodan/bop_toolkit/blob/master/docs/bop_datasets_format.md).

::

    DIR/camera.json                      fx fy cx cy width height depth_scale (+ cam_model)
    DIR/models/obj_NNNNNN.ply            one per category, millimetres, vertex normals + colours
    DIR/models/models_info.json          diameter, extent, symmetries (mm)
    DIR/train/000000/scene_camera.json   per image: cam_K or cam_model, cam_R_w2c, cam_t_w2c (mm)
    DIR/train/000000/scene_gt.json       per image: obj_id, instance_id, cam_R_m2c, cam_t_m2c (mm)
    DIR/train/000000/scene_gt_info.json  bbox_obj, bbox_visib, px_count_*, visib_fract
    DIR/train/000000/mask/, mask_visib/  {im_id:06d}_{gt_id:06d}.png (8-bit, 0/255)
    DIR/train/000000/rgb/                {im_id:06d}.<ext>: the images (hard links, copies or symlinks)

``im_id`` is the frame index; ``obj_id`` the category id (instances of one model share it).

Cameras follow BOP24 (the HOT3D-era format, read by bop_toolkit's ``inout.load_scene_camera``):
a scene camera carries *either* ``cam_K`` (BOP19, an undistorted pinhole) *or* ``cam_model``
``{projection_model_type, projection_params: [fx, fy, cx, cy, coeffs...], image_width,
image_height}``, which bop_toolkit hands to ``hand_tracking_toolkit.camera.model_by_name``.
A Kannala-Brandt camera is that toolkit's ``OculusVisionFishEye`` (arctan projection, radial
``k1..k4`` on the angle, then four tangential terms we write as 0), a pinhole with distortion
its ``OpenCV`` (``k1, k2, k3, p1, p2``), a pinhole without distortion plain ``cam_K``.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vispose.camera import EUCM, CameraModel, DoubleSphere, KannalaBrandt, Pinhole
from vispose.errors import VisposeError
from vispose.export.frame import ObjectRecord
from vispose.export.workers import FrameResult
from vispose.progress import say
from vispose.transforms import invert_T
from vispose.typing import assert_never

SPLIT = "train"
SCENE_ID = 0
MM = 1000.0

#: ``--bop-link``: how ``rgb/`` holds the images.
LINK_MODES = ("hardlink", "copy", "symlink")

#: hand_tracking_toolkit's name of the Kannala-Brandt (equidistant + k1..k4) model.
HTT_KANNALA_BRANDT = "OculusVisionFishEye"
#: ... and of the pinhole with radial-tangential distortion (k1, k2, k3, p1, p2).
HTT_OPENCV = "OpenCV"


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


def bop_camera(camera: CameraModel) -> dict[str, Any]:
    """The intrinsics part of a BOP scene camera: ``{"cam_K": 9 floats}`` for a pinhole without
    distortion, else ``{"cam_model": {...}}`` in the BOP24 layout (module docstring)."""
    fx, fy, cx, cy = float(camera.fx), float(camera.fy), float(camera.cx), float(camera.cy)
    dist = [float(v) for v in camera.distortion]
    match camera:  # the BOP adapter of the camera models
        case Pinhole():
            if not any(dist):
                return {"cam_K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]}
            k1, k2, p1, p2, k3 = dist
            model, coeffs = HTT_OPENCV, [k1, k2, k3, p1, p2]
        case KannalaBrandt():
            model, coeffs = HTT_KANNALA_BRANDT, [*dist, 0.0, 0.0, 0.0, 0.0]
        case DoubleSphere() | EUCM():
            raise VisposeError(f"no BOP camera model for {camera.model!r}")
        case _:
            assert_never(camera)
    return {
        "cam_model": {
            "projection_model_type": model,
            "projection_params": [fx, fy, cx, cy, *coeffs],
            "image_width": int(camera.width),
            "image_height": int(camera.height),
            "label": "camera",
            "serial_number": "",
        }
    }


def _mesh_colours(mesh: Any) -> Any:
    """``(V, 4)`` uint8 vertex colours of a mesh: its own, sampled from its texture, or grey."""
    visual = mesh.visual
    try:
        if visual.kind == "texture":
            visual = visual.to_color()
        if visual.kind in ("vertex", "face"):
            colours = np.asarray(visual.vertex_colors, dtype=np.uint8)
            if colours.shape == (len(mesh.vertices), 4):
                return colours
    except Exception:  # an odd texture: fall back to grey
        pass
    return np.tile(np.array([[160, 160, 160, 255]], np.uint8), (len(mesh.vertices), 1))


def write_models(models_dir: Path, infos: dict[int, Any]) -> None:
    """``obj_NNNNNN.ply`` (binary PLY in mm with vertex normals and colours, as BOP's models)
    and ``models_info.json`` (with the registry's symmetries)."""
    import trimesh

    from vispose.models import mesh_diameter

    info_json: dict[str, Any] = {}
    for cid in sorted(infos):
        info = infos[cid]
        mesh = info.load_mesh()
        vertices_mm = np.asarray(mesh.vertices, dtype=np.float64) * MM
        plain = trimesh.Trimesh(
            vertices=vertices_mm,
            faces=np.asarray(mesh.faces),
            vertex_normals=np.asarray(mesh.vertex_normals, dtype=np.float64),
            vertex_colors=_mesh_colours(mesh),
            process=False,
        )
        data = plain.export(file_type="ply", encoding="binary", vertex_normal=True)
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


def place_image(src: Path, dst: Path, mode: str, final_dir: Path) -> str:
    """Put image ``src`` at ``dst``: a hard link (else a copy), a copy, or a symlink relative
    to ``final_dir`` (where ``dst``'s folder will be once committed). Returns what was made."""
    if mode == "symlink":
        os.symlink(os.path.relpath(src, final_dir), dst)
        return "symlink"
    if mode == "hardlink":
        try:
            os.link(src, dst)
            return "hardlink"
        except OSError:  # another file system, or links not allowed: a copy
            pass
    shutil.copyfile(src, dst)
    return "copy"


def _gt_entry(rec: ObjectRecord) -> dict[str, Any]:
    """A ``scene_gt.json`` entry of one object record (millimetres)."""
    return {
        "obj_id": rec.category_id,
        "instance_id": rec.instance_id,
        "cam_R_m2c": _f(rec.cam_T_obj[:3, :3]),
        "cam_t_m2c": _f(rec.cam_T_obj[:3, 3] * MM),
        **({} if rec.pose_sigma is None else {"pose_sigma": rec.pose_sigma}),  # an extra field, as instance_id
    }


def _gt_info_entry(rec: ObjectRecord) -> dict[str, Any]:
    """A ``scene_gt_info.json`` entry of one object record."""
    return {
        "bbox_obj": _box(rec.bbox_obj),
        "bbox_visib": _box(rec.bbox_visib),
        "px_count_all": rec.px_count_all,
        "px_count_valid": rec.px_count_all,
        "px_count_visib": rec.px_count_visib,
        "visib_fract": rec.visib_fract,
    }


def write_bop(
    root: Path,
    scene: Path,
    final_root: Path,
    opened: Any,
    results: Sequence[FrameResult],
    infos: dict[int, Any],
    link: str = "hardlink",
) -> None:
    """Write the BOP JSON files, models and images (masks were written by the workers).

    ``link``: one of :data:`LINK_MODES`; symlinks are relative to where the folder will be
    once committed (``final_root``).
    """
    if link not in LINK_MODES:
        raise VisposeError(f"unknown BOP image mode {link!r}", key="--bop-link", hint=f"one of {', '.join(LINK_MODES)}")
    camera = opened.camera
    intrinsics = bop_camera(camera)
    scene_camera: dict[str, Any] = {}
    scene_gt: dict[str, Any] = {}
    scene_gt_info: dict[str, Any] = {}
    final_rgb = (final_root / scene_dir_name() / "rgb").absolute()
    made: dict[str, int] = {}
    for res in results:
        key = str(res.frame_index)
        cam_T_world = invert_T(res.world_T_cam)
        scene_camera[key] = {
            **intrinsics,
            "cam_R_w2c": _f(cam_T_world[:3, :3]),
            "cam_t_w2c": _f(cam_T_world[:3, 3] * MM),
            "depth_scale": 1.0,
            "image_file": res.file_name,
        }
        scene_gt[key] = [_gt_entry(rec) for rec in res.records]
        scene_gt_info[key] = [_gt_info_entry(rec) for rec in res.records]
        src = opened.sequence.path(res.frame_index).absolute()
        dst = scene / "rgb" / f"{res.frame_index:06d}{src.suffix.lower()}"
        try:
            kind = place_image(src, dst, link, final_rgb)
        except OSError as exc:
            raise VisposeError(
                f"cannot put the image into the BOP folder ({link}): {exc.strerror}",
                path=src,
                hint="try --bop-link copy" if link == "symlink" else None,
            ) from None
        made[kind] = made.get(kind, 0) + 1
    if link == "hardlink" and made.get("copy"):
        say(f"note: {made['copy']} BOP images were copied (the images are on another file system than {final_rgb})")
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
            **({} if "cam_K" in intrinsics else intrinsics),
            "vispose_camera": camera.to_dict(),
        },
    )
    try:
        write_models(root / "models", infos)
    except VisposeError:
        raise
    except Exception as exc:
        raise VisposeError(f"cannot write BOP models: {exc}", path=root / "models") from None
