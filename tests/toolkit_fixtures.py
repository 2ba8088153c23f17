"""Small COCO exports built from known poses and a camera, for the toolkit and metrics tests.

The files follow the export format (docs/format.md) without needing ``vispose.export``: poses
are drawn in front of the camera, boxes are the bounds of the projected model points.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from vispose.camera import UWHANDLES_CAMERA, KannalaBrandt
from vispose.models import default_registry
from vispose.transforms import matrix_to_quat, rotvec_to_matrix

SMALL_CAMERA: KannalaBrandt = UWHANDLES_CAMERA.scaled(0.25)  # 612 x 512


def random_rotation(rng: np.random.Generator, n: int = 1) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    from vispose.transforms import quat_to_matrix

    return quat_to_matrix(q / np.linalg.norm(q, axis=1, keepdims=True))


def model_vertices() -> dict[str, np.ndarray]:
    reg = default_registry()
    return {name: np.asarray(reg.get(name).load_mesh().vertices) for name in reg.names()}


def make_coco(
    n_images: int = 6,
    objects_per_image: int = 3,
    sequences: tuple[str, ...] = ("seq_a", "seq_b"),
    camera: KannalaBrandt = SMALL_CAMERA,
    seed: int = 0,
    with_poses: bool = True,
    ignore_every: int = 0,
    id_offset: int = 0,
) -> dict[str, Any]:
    """A COCO export dict; images alternate between ``sequences``; objects cycle through the
    shipped categories; every ``ignore_every``-th annotation is ignored (0: none)."""
    rng = np.random.default_rng(seed)
    reg = default_registry()
    names = reg.names()
    verts = model_vertices()
    cats = []
    for k, name in enumerate(names, start=1):
        info = reg.get(name)
        cats.append(
            {
                "id": k,
                "name": name,
                "model_file": str(info.path),
                "symmetry": info.symmetry.to_dict(),
                "diameter": info.diameter,
            }
        )
    cam = {"id": 1, **camera.to_dict()}
    images, anns = [], []
    aid = id_offset
    for i in range(n_images):
        iid = id_offset + i + 1
        seq = sequences[i % len(sequences)]
        images.append(
            {
                "id": iid,
                "file_name": f"{seq}/{i:06d}.png",
                "width": camera.width,
                "height": camera.height,
                "frame_index": i,
                "camera_id": 1,
                "sequence": seq,
                "world_T_cam": [0, 0, 0, 1, 0, 0, 0],
            }
        )
        for j in range(objects_per_image):
            aid += 1
            cat: dict[str, Any] = cats[j % len(cats)]
            # a direction within ~70 deg of the optical axis, 0.4..1.2 m away
            off = np.radians(rng.uniform(0, 70))
            az = rng.uniform(-np.pi, np.pi)
            d = np.array([np.sin(off) * np.cos(az), np.sin(off) * np.sin(az), np.cos(off)])
            t = d * rng.uniform(0.4, 1.2)
            R = random_rotation(rng)[0]
            pts = verts[cat["name"]] @ R.T + t
            uv = camera.project(pts)
            x0, y0 = np.clip(uv.min(axis=0), 0, [camera.width - 1, camera.height - 1])
            x1, y1 = np.clip(uv.max(axis=0), 0, [camera.width - 1, camera.height - 1])
            q = matrix_to_quat(R)
            ann: dict[str, Any] = {
                "id": aid,
                "image_id": iid,
                "category_id": cat["id"],
                "instance_id": j + 1,
                "bbox": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)],
                "bbox_amodal": [float(x0), float(y0), float(x1 - x0), float(y1 - y0)],
                "area": float((x1 - x0) * (y1 - y0) * 0.5),
                "visib_fract": float(rng.uniform(0.2, 1.0)),
                "iscrowd": 0,
                "center_uv": camera.project(t[None])[0].tolist(),
                "viewpoint": {"theta0": float(np.arcsin(d[1])), "phi0": float(np.arctan2(d[0], d[2]))},
                "ignore": bool(ignore_every and (aid - id_offset) % ignore_every == 0),
            }
            if with_poses:
                ann["pose"] = [*t.tolist(), *q.tolist()]
                ann["cam_R_m2c"] = R.ravel().tolist()
                ann["cam_t_m2c"] = t.tolist()
            anns.append(ann)
    return {
        "info": {"description": "toolkit test"},
        "images": images,
        "cameras": [cam],
        "annotations": anns,
        "categories": cats,
    }


def write_json(path: Path, data: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


def perfect_predictions(coco: dict[str, Any], with_annotation_id: bool = False) -> list[dict[str, Any]]:
    out = []
    for a in coco["annotations"]:
        p = {"image_id": a["image_id"], "category_id": a["category_id"], "pose": a["pose"], "score": 1.0}
        if with_annotation_id:
            p["annotation_id"] = a["id"]
        out.append(p)
    return out


def perturbed(pose7: list[float], dt: np.ndarray, rotvec: np.ndarray) -> list[float]:
    """``pose7`` moved by ``dt`` (camera frame) and rotated by ``rotvec`` (applied on the left)."""
    from vispose.transforms import quat_to_matrix

    R = rotvec_to_matrix(rotvec) @ quat_to_matrix(np.asarray(pose7[3:]))
    return [*(np.asarray(pose7[:3]) + dt).tolist(), *matrix_to_quat(R).tolist()]
