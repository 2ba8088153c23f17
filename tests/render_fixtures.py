"""Shared helpers of the renderer tests: handle meshes, poses and an independent CPU reference.

The reference casts one ray per pixel centre (``camera.unproject``) against the meshes with
trimesh's ray intersector; nothing of the GPU path is reused.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.ndimage import binary_dilation, binary_erosion
from scipy.spatial.transform import Rotation

from vispose.camera import UWHANDLES_CAMERA

REAL_MODELS = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "vispose" / "models"

#: The UWHandles fisheye at quarter resolution (612 x 512).
CAM_612 = UWHANDLES_CAMERA.scaled(0.25)


def gl_renderer_or_skip(camera=CAM_612):
    """A headless renderer, or skip when this machine has no usable OpenGL."""
    from vispose.errors import VisposeError
    from vispose.render import Renderer

    try:
        return Renderer(camera)
    except VisposeError as exc:  # pragma: no cover - depends on the machine
        pytest.skip(f"no OpenGL 4.1 context: {exc}")


def handle_meshes() -> dict[str, trimesh.Trimesh]:
    """The three handle models of the default registry (primitives if it is unavailable)."""
    try:
        from vispose.models import default_registry

        reg = default_registry()
        return {name: reg.get(name).load_mesh() for name in reg.names()}
    except Exception:  # the registry is another owner's; fall back to handle-like primitives
        t = trimesh.creation.box((0.18, 0.02, 0.02))
        t = trimesh.util.concatenate([t, trimesh.creation.box((0.02, 0.2, 0.02))])
        return {
            "t_handle": t,
            "cylinder": trimesh.creation.cylinder(0.025, 0.125, sections=48),
            "capsule": trimesh.creation.capsule(0.12, 0.02),
        }


def pose(t_xyz, rotvec=(0.0, 0.0, 0.0)) -> np.ndarray:
    """4x4 transform from a translation (m) and a rotation vector (rad)."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = t_xyz
    return m


def off_axis(distance: float, angle_deg: float, azimuth_deg: float = 0.0) -> np.ndarray:
    """Camera-frame point ``distance`` m away at ``angle_deg`` off the optical axis."""
    a, b = math.radians(angle_deg), math.radians(azimuth_deg)
    return distance * np.array([math.sin(a) * math.cos(b), math.sin(a) * math.sin(b), math.cos(a)])


def edge_pixel_box(camera, meshes_cam: list[trimesh.Trimesh], margin: int = 3):
    """Pixel box (u0, v0, u1, v1) holding the projected, densely sampled edges of the meshes."""
    pts = []
    for m in meshes_cam:
        e = m.vertices[m.edges_unique]
        s = np.linspace(0.0, 1.0, 33)[None, :, None]
        pts.append((e[:, :1] * (1 - s) + e[:, 1:] * s).reshape(-1, 3))
    p = np.concatenate(pts)
    uv, ok = camera.project_valid(p)
    uv = uv[ok]
    if len(uv) == 0:
        return None
    u0, v0 = np.floor(uv.min(axis=0)).astype(int) - margin
    u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + margin
    return (max(u0, 0), max(v0, 0), min(u1, camera.width - 1), min(v1, camera.height - 1))


def raycast(camera, scene: list[tuple[trimesh.Trimesh, np.ndarray, int]], box=None):
    """Reference (ids, distance) by ray casting: scene = [(mesh, cam_T_obj, object_id)].

    One ray per pixel centre from ``camera.unproject``; each triangle is intersected
    (Moeller-Trumbore, float64) with the rays inside the pixel box of its densely sampled,
    projected edges. Rays beyond ``camera.max_angle`` are background. Pixels outside ``box``
    (default: the box of all projected edges) are background.
    """
    h, w = camera.height, camera.width
    ids = np.zeros((h, w), dtype=np.int32)
    dist = np.full((h, w), np.inf)
    meshes_cam = [m.copy().apply_transform(t) for m, t, _ in scene]
    if box is None:
        box = edge_pixel_box(camera, meshes_cam)
        if box is None:
            return ids, dist
    u0, v0, u1, v1 = box
    uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
    pix = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)
    rays, valid = camera.unproject_valid(pix)
    bh, bw = uu.shape
    rays = rays.reshape(bh, bw, 3)
    valid = valid.reshape(bh, bw)
    s = np.linspace(0.0, 1.0, 17)[None, :, None]
    for mesh_cam, (_, _, oid) in zip(meshes_cam, scene):
        tri = np.asarray(mesh_cam.triangles, dtype=np.float64)
        edges = np.concatenate([tri[:, [i]] * (1 - s) + tri[:, [(i + 1) % 3]] * s for i in range(3)], axis=1)
        uv = camera.project(edges.reshape(-1, 3)).reshape(len(tri), -1, 2)
        lo = np.floor(uv.min(axis=1)).astype(int) - 1
        hi = np.ceil(uv.max(axis=1)).astype(int) + 1
        for f in range(len(tri)):
            a0, b0 = max(lo[f, 0], u0), max(lo[f, 1], v0)
            a1, b1 = min(hi[f, 0], u1), min(hi[f, 1], v1)
            if a0 > a1 or b0 > b1:
                continue
            r = rays[b0 - v0 : b1 - v0 + 1, a0 - u0 : a1 - u0 + 1]
            p0, p1, p2 = tri[f]
            e1, e2 = p1 - p0, p2 - p0
            pv = np.cross(r, e2)
            det = pv @ e1
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tv = -p0
                uu_ = (pv @ tv) * inv
                qv = np.cross(tv, e1)
                vv_ = (r @ qv) * inv
                t = (e2 @ qv) * inv
                hit = (np.abs(det) > 1e-15) & (uu_ >= 0) & (vv_ >= 0) & (uu_ + vv_ <= 1) & (t > 0)
            hit &= valid[b0 - v0 : b1 - v0 + 1, a0 - u0 : a1 - u0 + 1]
            sub_d = dist[b0 : b1 + 1, a0 : a1 + 1]
            sub_i = ids[b0 : b1 + 1, a0 : a1 + 1]
            closer = hit & (t < sub_d)
            sub_d[closer] = t[closer]
            sub_i[closer] = oid
    return ids, dist


def iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else np.count_nonzero(a & b) / union


def max_boundary_offset_ok(mask: np.ndarray, ref: np.ndarray) -> bool:
    """True when every pixel where ``mask`` and ``ref`` differ lies within 1 px of ref's boundary."""
    band = binary_dilation(ref) & ~binary_erosion(ref)
    return bool(np.all(band[mask != ref]))
