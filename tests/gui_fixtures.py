"""Small annotation projects and an Xvfb display for the annotator's tests.

``make_sequence`` writes a few fisheye-sized frames with texture, a Kalibr camchain, camera
poses circling an object at the world origin, and a project holding one instance of a shipped
model there. ``xvfb_display`` starts a private X server on a free display number.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from vispose.camera import KannalaBrandt
from vispose.transforms import make_T


@dataclass(frozen=True)
class TinySequence:
    root: Path
    images: Path
    camchain: Path
    poses: Path
    project: Path
    camera: KannalaBrandt
    world_T_cam: list[np.ndarray]
    world_T_obj: np.ndarray


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """``world_T_cam`` of an OpenCV camera at ``eye`` looking at ``target`` (image up = world -y)."""
    up = np.array([0.0, -1.0, 0.0])
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(-up, z)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)


def write_tag_files(root: Path, cam: KannalaBrandt, world_T_cam: list[np.ndarray]) -> None:
    """``tag_corners.txt`` and ``poses.yaml`` as ``vispose tagslam`` writes them, for one tag on
    the floor seen in every frame (corners exact but for 1.5 px on one corner)."""
    import yaml

    from vispose.tagslam.outputs import tag_map_document
    from vispose.tagslam.tag_model import tag_corners_tag

    world_T_tag = make_T(np.diag([1.0, -1.0, -1.0]), [0.08, 0.06, 0.05])
    corners = tag_corners_tag(0.06) @ world_T_tag[:3, :3].T + world_T_tag[:3, 3]
    lines = ["# time_stamp tagid cameraid corner u v"]
    for i, T in enumerate(world_T_cam):
        c = np.linalg.inv(T)
        uv = cam.project(corners @ c[:3, :3].T + c[:3, 3])
        for k in range(4):
            lines.append(f"{i} 5 0 {k} {uv[k, 0] + (1.5 if k == 0 else 0.0):.3f} {uv[k, 1]:.3f}")
    (root / "tag_corners.txt").write_text("\n".join(lines) + "\n")
    (root / "poses.yaml").write_text(yaml.safe_dump(tag_map_document({5: world_T_tag}, {5: 0.06}, {})))


def make_sequence(
    root: Path,
    n_frames: int = 6,
    size: tuple[int, int] = (320, 256),
    *,
    with_project: bool = True,
    with_tags: bool = False,
) -> TinySequence:
    """Write a tiny sequence under ``root`` (see the module docstring)."""
    from vispose.calib import save_camera_kalibr
    from vispose.poses import save_pose_csv

    w, h = size
    f = w / 3.2
    cam = KannalaBrandt.create(w, h, f, f, (w - 1) / 2, (h - 1) / 2, (0.0, 0.0, 0.0, 0.0), max_angle=np.radians(95))
    images = root / "images"
    images.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    poses = {}
    world_T_cam = []
    for i in range(n_frames):
        a = np.radians(-20 + 40 * i / max(n_frames - 1, 1))
        eye = np.array([0.45 * np.sin(a), -0.05, -0.45 * np.cos(a)])
        T = look_at(eye, np.zeros(3))
        world_T_cam.append(T)
        img = np.full((h, w, 3), 70, np.uint8)
        img[:] = (rng.random((h, w, 1)) * 50 + 40).astype(np.uint8)
        for k in range(0, w, 32):
            cv2.line(img, ((k + 8 * i) % w, 0), ((k + 8 * i) % w, h - 1), (120, 110, 100), 1)
        cv2.putText(img, f"{i}", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
        name = f"{i:06d}.png"
        cv2.imwrite(str(images / name), img)
        poses[name] = T
    camchain = root / "camchain.yaml"
    save_camera_kalibr(camchain, cam)
    pose_csv = root / "camera_poses.csv"
    save_pose_csv(pose_csv, poses)
    if with_tags:
        write_tag_files(root, cam, world_T_cam)
    world_T_obj = make_T(np.eye(3), [0.0, 0.0, 0.0])
    project_path = root / "scene.vispose.json"
    if with_project:
        from vispose.project import new_project, save_project

        project = new_project(images, camchain, pose_csv, name="scene")
        project.add_instance("umichhandle", world_T_obj, name="handle")
        save_project(project, project_path)
    return TinySequence(root, images, camchain, pose_csv, project_path, cam, world_T_cam, world_T_obj)


def _free_display() -> int:
    for n in range(90, 200):
        if not Path(f"/tmp/.X11-unix/X{n}").exists() and not Path(f"/tmp/.X{n}-lock").exists():
            return n
    raise RuntimeError("no free X display number")


@contextlib.contextmanager
def xvfb_display(width: int = 1600, height: int = 1200) -> Iterator[str]:
    """Start ``Xvfb`` on a free display, set ``DISPLAY`` for the block, stop it afterwards."""
    exe = shutil.which("Xvfb")
    if exe is None:
        raise FileNotFoundError("Xvfb")
    n = _free_display()
    proc = subprocess.Popen(
        [exe, f":{n}", "-screen", "0", f"{width}x{height}x24", "-nolisten", "tcp"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        for _ in range(100):
            if Path(f"/tmp/.X11-unix/X{n}").exists():
                break
            if proc.poll() is not None:
                raise RuntimeError("Xvfb exited at start")
            time.sleep(0.05)
        old = os.environ.get("DISPLAY")
        os.environ["DISPLAY"] = f":{n}"
        try:
            yield f":{n}"
        finally:
            if old is None:
                os.environ.pop("DISPLAY", None)
            else:
                os.environ["DISPLAY"] = old
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
