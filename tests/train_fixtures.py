"""Tiny fisheye data for the training tests, built once per test process (cached).

:func:`tiny_dataset` is the real pipeline: ``uwhandles.synth`` generates a few frames of the
``tiny`` preset (612 x 512, the real lens scaled by 0.25) and ``vispose export`` writes their COCO
file from the ground-truth camera poses and object map. Where those packages are unavailable it
falls back to :func:`write_dataset`: two shipped handle models at random poses rendered through a
small Kannala-Brandt camera, with a COCO file in the same layout."""

from __future__ import annotations

import atexit
import functools
import json
import shutil
import tempfile
from pathlib import Path

import cv2
import numpy as np

from vispose.camera import KannalaBrandt
from vispose.models import default_registry
from vispose.transforms import T_to_pose7, make_T, quat_to_matrix

TINY_CAMERA = KannalaBrandt.create(
    192, 160, 58.0, 58.0, 95.5, 79.5, k=(0.01, -0.002, 0.0, 0.0), max_angle=np.radians(95.0)
)
CATEGORIES = ("umichhandle", "soihandle")

#: The tiny training configuration the tests use (every variant trains in a few seconds).
TINY_CONFIG = {
    "downsample": 4.0,
    "batch_size": 2,
    "iterations": 150,
    "lr": 2.0e-3,
    "lr_decay_every": 0,
    "num_workers": 0,
    "cache_images": True,
    "log_every": 25,
    "val_every": 150,
    "checkpoint_every": 75,
    "max_val_samples": 0,
    "device": "cpu",
    "model": {
        "width": 4,
        "fuse_channels": 16,
        "roi_size": 8,
        "silhouette_size": 16,
        "head_channels": 16,
        "fc_width": 64,
        "dropout": 0.0,
        "stage2_width": 4,
    },
    "perspective": {"size": 48, "focal": 40.0},
    "references": {"views": 4, "size": 16, "channels": 4},
    "silhouettes": {"bank_size": 48, "render_size": 64},
    "stage2": {"batch_size": 8, "lr": 2.0e-3},
}


def _background(rng: np.random.Generator, cam: KannalaBrandt) -> np.ndarray:
    small = rng.uniform(40, 140, size=(cam.height // 16 + 2, cam.width // 16 + 2, 3)).astype(np.float32)
    img = cv2.resize(small, (cam.width, cam.height), interpolation=cv2.INTER_CUBIC)
    return np.clip(img + rng.normal(0, 4, img.shape), 0, 255).astype(np.uint8)


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    while True:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        if np.degrees(np.arccos(d[2])) < 65:
            break
    q = rng.normal(size=4)
    return make_T(quat_to_matrix(q / np.linalg.norm(q)), d * rng.uniform(0.25, 0.5))


def _bbox(mask: np.ndarray) -> list[float]:
    ys, xs = np.nonzero(mask)
    return [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1), float(ys.max() - ys.min() + 1)]


def write_dataset(root: Path, n_frames: int, seed: int, camera: KannalaBrandt = TINY_CAMERA) -> Path:
    """Render ``n_frames`` images into ``root/images`` and write ``root/annotations.json``; returns that file."""
    from vispose.render import Renderer, RenderObject

    rng = np.random.default_rng(seed)
    reg = default_registry()
    renderer = Renderer(camera)
    handles = [renderer.upload(reg.get(n).load_mesh()) for n in CATEGORIES]
    (root / "images").mkdir(parents=True, exist_ok=True)
    images: list[dict] = []
    anns: list[dict] = []
    for f in range(n_frames):
        poses = [_random_pose(rng) for _ in CATEGORIES]
        objs = [RenderObject(h, T, object_id=k + 1) for k, (h, T) in enumerate(zip(handles, poses))]
        res = renderer.render(np.eye(4), objs, background=_background(rng, camera))
        name = f"{f:06d}.png"
        cv2.imwrite(str(root / "images" / name), res.color)
        images.append(
            {
                "id": f + 1,
                "file_name": name,
                "width": camera.width,
                "height": camera.height,
                "camera_id": 1,
                "frame_index": f,
            }
        )
        amodal = renderer.amodal_masks(np.eye(4), objs)
        for k, T in enumerate(poses):
            visible = res.ids == k + 1
            if visible.sum() < 4:
                continue
            full = amodal[k + 1]
            pose7 = T_to_pose7(T)
            anns.append(
                {
                    "id": len(anns) + 1,
                    "image_id": f + 1,
                    "category_id": k + 1,
                    "instance_id": k + 1,
                    "bbox": _bbox(visible),
                    "bbox_amodal": _bbox(full),
                    "area": int(visible.sum()),
                    "visib_fract": float(visible.sum() / max(full.sum(), 1)),
                    "iscrowd": 0,
                    "ignore": False,
                    "pose": [float(v) for v in pose7],
                    "cam_R_m2c": [float(v) for v in T[:3, :3].ravel()],
                    "cam_t_m2c": [float(v) for v in T[:3, 3]],
                }
            )
    renderer.release()
    cats = []
    for k, n in enumerate(CATEGORIES):
        info = reg.get(n)
        cats.append({"id": k + 1, "name": n, "symmetry": info.symmetry.to_dict(), "diameter": info.model_diameter()})
    coco = {
        "info": {"description": "train test fixture"},
        "images": images,
        "cameras": [{"id": 1, **camera.to_dict()}],
        "annotations": anns,
        "categories": cats,
    }
    path = root / "annotations.json"
    path.write_text(json.dumps(coco), encoding="utf-8")
    return path


SYNTH_FRAMES = 6


def temp_dir(prefix: str) -> Path:
    """A temporary folder removed when the test process exits."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    atexit.register(shutil.rmtree, path, True)
    return path


@functools.cache
def _tiny() -> tuple[Path, Path]:
    root = temp_dir("uwh-train-fixture-")
    try:
        from uwhandles.synth import generate
        from vispose.export import export_coco
        from vispose.project import new_project
    except ImportError:  # the synthetic generator or the exporter is not installed
        return write_dataset(root, 10, 0), root / "images"
    seq = root / "sequence"
    generate(seq, preset="tiny", frames=SYNTH_FRAMES, quiet=True)
    gt = seq / "ground_truth"
    project = new_project(
        seq / "images",
        seq / "camchain.yaml",
        gt / "camera_poses.csv",
        models=seq / "models.yaml",
        objects=gt / "objects.yaml",
        name="train-tests",
    )
    ann = root / "annotations.json"
    export_coco(project, ann)
    return ann, seq / "images"


def tiny_dataset() -> Path:
    """The COCO file of the cached tiny data set."""
    return _tiny()[0]


def tiny_images() -> Path:
    """Its image folder."""
    return _tiny()[1]
