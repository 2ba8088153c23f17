"""Synthetic tag scenes for the tag SLAM tests: a CPU per-pixel ray caster with exact ground truth.

Each pixel is supersampled (``ss`` x ``ss`` rays from ``camera.unproject``); every ray is
intersected with the planes of the tags it can reach and the tag texture
(:func:`vispose.tagslam.tag_model.tag_image`, quiet border included) is sampled at the hit point
(nearest cell, so the supersampling does the anti-aliasing). The rest of the image is a flat
grey background. Only the pixels inside each tag's projected bounding box are traced.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from vispose.camera import UWHANDLES_CAMERA, KannalaBrandt
from vispose.tagslam.tag_model import tag_image, tag_to_texture, texture_extent
from vispose.transforms import T_to_pose7, invert_T, make_T, rotvec_to_matrix

BACKGROUND = 150


@dataclass(frozen=True)
class SceneTag:
    tag_id: int
    size: float
    world_T_tag: np.ndarray  # (4, 4)


def _subpixel_rays(camera: KannalaBrandt, ss: int, u0: int, v0: int, u1: int, v1: int) -> tuple[np.ndarray, np.ndarray]:
    """Rays (h, w, ss*ss, 3) through the sub-pixel samples of a pixel box, and their validity."""
    offs = (np.arange(ss) + 0.5) / ss - 0.5
    du, dv = np.meshgrid(offs, offs)
    u, v = np.meshgrid(np.arange(u0, u1, dtype=np.float64), np.arange(v0, v1, dtype=np.float64))
    uv = np.stack([(u[..., None] + du.ravel()).ravel(), (v[..., None] + dv.ravel()).ravel()], axis=1)
    rays, ok = camera.unproject_valid(uv)
    h, w = v1 - v0, u1 - u0
    return rays.reshape(h, w, ss * ss, 3), ok.reshape(h, w, ss * ss)


def render(
    camera: KannalaBrandt, world_T_cam: np.ndarray, tags: list[SceneTag], ss: int = 3, noise: float = 0.0, seed: int = 0
) -> np.ndarray:
    """A BGR uint8 image of ``tags`` seen from ``world_T_cam`` (exact fisheye geometry), with
    optional Gaussian pixel noise of ``noise`` grey levels."""
    acc = np.full((camera.height, camera.width, ss * ss), float(BACKGROUND))
    depth = np.full((camera.height, camera.width, ss * ss), np.inf)
    cam_T_world = invert_T(world_T_cam)
    for tag in tags:
        cam_T_tag = cam_T_world @ tag.world_T_tag
        R, t = cam_T_tag[:3, :3], cam_T_tag[:3, 3]
        normal = R[:, 2]
        if float(normal @ -t) >= 0:  # the camera is behind the printed face (z points into it)
            continue
        half = 0.5 * texture_extent(tag.size)
        g = np.linspace(-half, half, 33)
        gx, gy = np.meshgrid(g, g)
        grid = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
        uv, valid = camera.project_valid(grid @ R.T + t)
        if not np.any(valid):
            continue
        # bounding box of the visible samples, grown by the largest gap between neighbours
        uvg = uv.reshape(33, 33, 2)
        step = max(
            float(np.nanmax(np.linalg.norm(np.diff(uvg, axis=0), axis=2))),
            float(np.nanmax(np.linalg.norm(np.diff(uvg, axis=1), axis=2))),
        )
        pad = int(math.ceil(min(step, 50.0))) + 2
        uvv = uv[valid]
        u0 = max(int(math.floor(uvv[:, 0].min())) - pad, 0)
        v0 = max(int(math.floor(uvv[:, 1].min())) - pad, 0)
        u1 = min(int(math.ceil(uvv[:, 0].max())) + pad + 1, camera.width)
        v1 = min(int(math.ceil(uvv[:, 1].max())) + pad + 1, camera.height)
        if u0 >= u1 or v0 >= v1:
            continue
        r, ok = _subpixel_rays(camera, ss, u0, v0, u1, v1)
        denom = r @ normal
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (normal @ t) / denom
        hit = ok & (lam > 0) & np.isfinite(lam)
        p_tag = (r * np.where(hit, lam, 0.0)[..., None] - t) @ R  # R^T (p - t)
        tex = tag_to_texture(p_tag.reshape(-1, 3), tag.size).reshape(*p_tag.shape[:-1], 2)
        inside = hit & np.all((tex >= 0) & (tex < 1), axis=-1)
        closer = inside & (lam < depth[v0:v1, u0:u1])
        img = tag_image(tag.tag_id)
        n = img.shape[0]
        ci = np.clip((tex * n).astype(int), 0, n - 1)
        val = img[ci[..., 1], ci[..., 0]].astype(np.float64)
        acc[v0:v1, u0:u1] = np.where(closer, val, acc[v0:v1, u0:u1])
        depth[v0:v1, u0:u1] = np.where(closer, lam, depth[v0:v1, u0:u1])
    img = acc.mean(axis=2)
    if noise > 0:
        img = img + np.random.default_rng(seed).normal(0.0, noise, img.shape)
    gray = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return cv2.cvtColor(gray, cv2.COLOR_GRAY2BGR)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """world_T_cam of an OpenCV camera at ``eye`` looking at ``target`` (y down ~ -up, up = +z default)."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)


def floor_tag(
    tag_id: int, size: float, x: float, y: float, yaw: float = 0.0, tilt: tuple[float, float] = (0, 0)
) -> SceneTag:
    """A tag lying on the floor z = 0 with its printed face up (tag z points down, into the floor)."""
    face_up = np.diag([1.0, -1.0, -1.0])  # tag frame z = -world z
    R = rotvec_to_matrix(np.array([tilt[0], tilt[1], yaw])) @ face_up
    return SceneTag(tag_id, size, make_T(R, np.array([x, y, 0.0])))


def small_camera(scale: float = 0.3) -> KannalaBrandt:
    return UWHANDLES_CAMERA.scaled(scale)


def write_sequence(
    root: Path,
    camera: KannalaBrandt,
    world_T_cams: list[np.ndarray],
    tags: list[SceneTag],
    anchor_id: int,
    default_size: float,
    ss: int = 3,
    noise: float = 0.0,
) -> dict:
    """Render a sequence to ``root/images``; write ``root/tags.yaml``; return the ground truth."""
    images = root / "images"
    images.mkdir(parents=True, exist_ok=True)
    names = []
    for i, T in enumerate(world_T_cams):
        img = render(camera, T, tags, ss=ss, noise=noise, seed=i)
        name = f"{i:06d}.png"
        cv2.imwrite(str(images / name), img)
        names.append(name)
    anchor = next(t for t in tags if t.tag_id == anchor_id)
    cfg = {
        "default_tag_size": default_size,
        "tag_family": "tag36h11",
        "tag_sizes": {t.tag_id: t.size for t in tags if abs(t.size - default_size) > 1e-12},
        "anchor": {"id": anchor_id, "pose": [float(v) for v in T_to_pose7(anchor.world_T_tag)]},
        "unknown_tags": "default_size",
    }
    (root / "tags.yaml").write_text(yaml.safe_dump(cfg))
    return {"names": names, "world_T_cam": world_T_cams, "tags": {t.tag_id: t for t in tags}}


def tag_grid(ids: list[int], size: float, spacing: float, cols: int, seed: int = 0) -> list[SceneTag]:
    """Tags on the floor in a grid centred on the origin, random yaw, slight random tilt."""
    rng = np.random.default_rng(seed)
    rows = int(math.ceil(len(ids) / cols))
    out = []
    for n, tid in enumerate(ids):
        r, c = divmod(n, cols)
        x = (c - (cols - 1) / 2) * spacing
        y = (r - (rows - 1) / 2) * spacing
        tilt = tuple(rng.uniform(-0.15, 0.15, 2)) if n else (0.0, 0.0)
        out.append(floor_tag(tid, size, x, y, rng.uniform(-np.pi, np.pi) if n else 0.0, tilt))
    return out


def orbit(n: int, radius: float, height: float, target_radius: float = 0.0, wobble: float = 0.05, seed: int = 0):
    """Camera poses on a circle above the floor, looking down at points near the centre."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([radius * np.cos(a), radius * np.sin(a), height + wobble * np.sin(3 * a)])
        target = np.array([target_radius * np.cos(a + 1.0), target_radius * np.sin(a + 1.0), 0.0])
        target = target + rng.normal(0, 0.01, 3) * [1, 1, 0]
        out.append(look_at(eye, target))
    return out


def line_of_tags(ids: list[int], size: float, spacing: float, seed: int = 0) -> list[SceneTag]:
    """Tags on the floor along the x axis, ``spacing`` apart, random yaw and slight tilt."""
    rng = np.random.default_rng(seed)
    out = []
    for n, tid in enumerate(ids):
        tilt = tuple(rng.uniform(-0.1, 0.1, 2)) if n else (0.0, 0.0)
        out.append(floor_tag(tid, size, n * spacing, rng.uniform(-0.03, 0.03), rng.uniform(-np.pi, np.pi), tilt))
    return out


def low_sweep(
    n: int, x0: float, x1: float, height: float, seed: int = 0, ahead: float = 0.12, swing: float = 0.08
) -> list[np.ndarray]:
    """A camera sweeping along x close above the floor, looking down and ``ahead`` (m) forward."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        s = i / max(n - 1, 1)
        x = x0 + (x1 - x0) * s
        eye = np.array([x, 0.04 * np.sin(6 * s), height + 0.03 * np.sin(4 * s)])
        look = ahead + swing * np.sin(5 * s)
        target = np.array([x + look, 0.05 * np.sin(3 * s) + rng.normal(0, 0.005), 0.0])
        out.append(look_at(eye, target, up=np.array([1.0, 0.3 * np.sin(7 * s), 0.0])))
    return out
