"""Small scenes for the project/export tests: a fisheye camera, box-shaped models, camera poses
and blank frames written to a temporary folder (the export never reads pixels)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh
import yaml

from vispose.camera import KannalaBrandt
from vispose.poses import save_pose_csv
from vispose.transforms import T_to_pose7, make_T, rotvec_to_matrix

CAMERA = KannalaBrandt.create(
    160, 128, 52.0, 52.0, 79.5, 63.5, k=(0.01, -0.005, 0.001, 0.0), max_angle=math.radians(95.0)
)


@dataclass
class Scene:
    root: Path
    images: Path
    camera: Path
    poses: Path
    models: Path
    objects: Path
    world_T_cam: dict[str, np.ndarray]
    world_T_obj: dict[int, np.ndarray]
    models_of: dict[int, str]


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """world_T_cam of an OpenCV camera at ``eye`` looking at ``target`` (``up``: image up)."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=np.float64))
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)


def write_scene(
    root: Path,
    *,
    frames: int = 6,
    camera: KannalaBrandt = CAMERA,
    poseless: tuple[int, ...] = (),
    models: dict[str, tuple[float, float, float]] | None = None,
    placements: list[tuple[int, str, np.ndarray]] | None = None,
    cameras: list[np.ndarray] | None = None,
) -> Scene:
    """Write images/, camchain.yaml, camera_poses.csv, models.yaml (+ PLY boxes), objects.yaml.

    Default: two models (``boxa`` 8x4x2 cm, ``boxb`` 5 cm cube), three instances (two of
    ``boxa``) near the world origin, the camera circling them 0.5 m away.
    """
    from vispose.calib import save_camera_kalibr

    root.mkdir(parents=True, exist_ok=True)
    images = root / "images"
    images.mkdir(exist_ok=True)
    models = models or {"boxa": (0.08, 0.04, 0.02), "boxb": (0.05, 0.05, 0.05)}
    reg = {}
    for name, ext in models.items():
        mesh = trimesh.creation.box(extents=ext)
        mesh.export(root / f"{name}.ply")
        reg[name] = {
            "file": f"{name}.ply",
            "units": "m",
            "symmetry": {"discrete": [{"axis": [0, 0, 1], "angle_deg": 180}]},
        }
    (root / "models.yaml").write_text(yaml.safe_dump({"models": reg}, sort_keys=False))
    if placements is None:
        placements = [
            (1, "boxa", make_T(rotvec_to_matrix([0.0, 0.0, 0.3]), [0.0, 0.0, 0.0])),
            (2, "boxa", make_T(rotvec_to_matrix([0.2, 0.0, -0.5]), [0.12, 0.05, 0.0])),
            (3, "boxb", make_T(np.eye(3), [-0.1, -0.06, 0.01])),
        ]
    objs = [{"id": i, "model": m, "world_T_obj": [float(v) for v in T_to_pose7(T)]} for i, m, T in placements]
    (root / "ground_truth").mkdir(exist_ok=True)
    (root / "ground_truth" / "objects.yaml").write_text(yaml.safe_dump({"objects": objs}, sort_keys=False))
    save_camera_kalibr(root / "camchain.yaml", camera)
    blank = np.full((camera.height, camera.width, 3), 90, np.uint8)
    poses: dict[str, np.ndarray] = {}
    if cameras is not None:
        frames = len(cameras)
    for i in range(frames):
        name = f"{i:06d}.png"
        cv2.imwrite(str(images / name), blank)
        if i in poseless:
            continue
        if cameras is not None:
            poses[name] = cameras[i]
            continue
        a = 2 * math.pi * i / max(frames, 1)
        eye = np.array([0.45 * math.cos(a), 0.45 * math.sin(a), 0.25])
        poses[name] = look_at(eye, np.array([0.0, 0.0, 0.0]))
    save_pose_csv(root / "camera_poses.csv", poses)
    return Scene(
        root,
        images,
        root / "camchain.yaml",
        root / "camera_poses.csv",
        root / "models.yaml",
        root / "ground_truth" / "objects.yaml",
        poses,
        {i: T for i, _, T in placements},
        {i: m for i, m, _ in placements},
    )


def make_project(scene: Scene, **kw):
    from vispose.project import new_project

    return new_project(scene.images, scene.camera, scene.poses, models=scene.models, objects=scene.objects, **kw)


def box_iou(a, b) -> float:
    """IoU of two [x, y, w, h] boxes in whole pixels."""
    ax1, ay1 = a[0] + a[2], a[1] + a[3]
    bx1, by1 = b[0] + b[2], b[1] + b[3]
    iw = max(0, min(ax1, bx1) - max(a[0], b[0]))
    ih = max(0, min(ay1, by1) - max(a[1], b[1]))
    inter = iw * ih
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0
