"""The outline-to-edge alignment of one object over its frames: outline points from the
renderer, their matches to image edges, residuals with their Jacobian and per-frame scores."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from vispose.project.outline import EdgeMaps, edge_maps, match_edges, outline
from vispose.project.refine.options import SCORE_TRUNCATE_PX, RefineOptions
from vispose.project.regions import REGION_MAX_PX, colour_posterior, match_regions
from vispose.project.uncertainty import projection_jacobian
from vispose.transforms import invert_T, rotvec_to_matrix
from vispose.typing import F32, F64, U8, Mask


@dataclass
class Frame:
    index: int
    name: str
    world_T_cam: F64
    image: U8
    roi: tuple[float, float, float, float] = (0.0, 0.0, math.inf, math.inf)  # full-resolution box
    maps: dict[float, EdgeMaps] = field(default_factory=dict)
    chamfer: dict[float, F32] = field(default_factory=dict)


#: Per frame: outline points in the object frame, their image normals, the camera, its scale and
#: how far each normal's line runs inside and outside the silhouette (pixels of that scale).
Observation = tuple[Frame, F64, F64, Any, float, F64]


def apply_step(x: F64, T0: F64, centre_world: F64) -> F64:
    """``world_T_obj`` after turning by ``x[:3]`` about ``centre_world`` and moving by ``x[3:]``:
    one step ``(6,)`` gives ``(4, 4)``, a batch ``(G, 6)`` gives ``(G, 4, 4)``."""
    x = np.asarray(x, dtype=np.float64)
    T0 = np.asarray(T0, dtype=np.float64)
    R = rotvec_to_matrix(x[..., :3])
    T = np.broadcast_to(T0, (*x.shape[:-1], 4, 4)).copy()
    T[..., :3, :3] = R @ T0[:3, :3]
    T[..., :3, 3] = R @ (T0[:3, 3] - centre_world) + centre_world + x[..., 3:]
    return T


class Problem:
    """The outline-to-edge alignment of one object over its frames."""

    def __init__(
        self,
        renderer: Any,
        camera: Any,
        frames: list[Frame],
        objects_for: Callable[[F64, Frame], Sequence[Any]],
        object_id: int,
        centre_obj: F64,
        options: RefineOptions,
    ) -> None:
        self.renderer, self.camera, self.frames = renderer, camera, frames
        self.objects_for, self.object_id, self.options = objects_for, object_id, options
        self.centre_obj = centre_obj
        self._posteriors: dict[int, tuple[F64, F32 | None]] = {}

    def _camera_at(self, scale: float) -> Any:
        full = max(self.camera.width, self.camera.height)
        s = min(scale, self.options.max_size_px / full) if scale >= 1.0 else scale
        return self.camera if s >= 0.999 else self.camera.scaled(s), s

    def maps(self, f: Frame, s: float, cam: Any) -> EdgeMaps:
        if s not in f.maps:
            # only the region the object can reach (its box at the start, padded), cropped at
            # full resolution on a 4-pixel grid (both corners: a crop of odd size would be
            # resized by a factor a little off s, its far side then off by up to half a pixel)
            # and then scaled: pixel i of the crop at scale s is pixel u0 * s + i of the scaled
            # image (pixel centres at integers)
            h, w = f.image.shape[:2]
            u0, v0 = (max(0, int(c) // 4 * 4) for c in f.roi[:2])
            u1, v1 = (min(n, (int(math.ceil(c)) + 7) // 4 * 4) for n, c in ((w, f.roi[2]), (h, f.roi[3])))
            crop = f.image[v0:v1, u0:u1]
            if s < 0.999:
                size = (max(1, round((u1 - u0) * s)), max(1, round((v1 - v0) * s)))
                crop = np.asarray(cv2.resize(crop, size, interpolation=cv2.INTER_AREA), dtype=np.uint8)
            f.maps[s] = edge_maps(np.ascontiguousarray(crop), (u0 * s, v0 * s))
        return f.maps[s]

    def observations(self, T: F64, scale: float) -> list[Observation]:
        """Per frame: outline points in the object frame, their image normals, the camera and scale."""
        cam, s = self._camera_at(scale)
        self.renderer.set_camera(cam)
        self._posteriors.clear()
        out = []
        for f in self.frames:
            roi = (
                int(f.roi[0] * s),
                int(f.roi[1] * s),
                int(math.ceil(f.roi[2] * s)) + 1,
                int(math.ceil(f.roi[3] * s)) + 1,
            )
            uv, normals, pts_cam, runs = outline(
                self.renderer, cam, f.world_T_cam, self.objects_for(T, f), self.object_id, self.options.max_points, roi
            )
            if len(uv) == 0:
                continue
            obj_T_cam = invert_T(T) @ f.world_T_cam
            pts_obj = pts_cam @ obj_T_cam[:3, :3].T + obj_T_cam[:3, 3]
            out.append((f, pts_obj, normals, cam, s, runs))
        return out

    def residuals(self, T: F64, obs: list[Observation], radius: float, regions: bool = False) -> tuple[F64, F64]:
        """Normal distances (pixels of each level) of the outline points at ``T`` to their
        nearest edges and the match validity (0/1). ``regions``: the colour contour
        (:func:`vispose.project.regions.match_regions`) where a line decides it, the nearest
        edge elsewhere."""
        r, w, _ = self.residuals_by_kind(T, obs, radius, regions)
        return r, w

    def residuals_by_kind(
        self, T: F64, obs: list[Observation], radius: float, regions: bool = False
    ) -> tuple[F64, F64, Mask]:
        """:meth:`residuals` and which points the colour contour matched (the rest: the nearest
        edge), for fitting each matcher's own offset from the silhouette."""
        rs, ws, ks = [], [], []
        for f, pts_obj, normals, cam, s, runs in obs:
            maps = self.maps(f, s, cam)
            uv = np.asarray(cam.project(self._points_cam(T, f, pts_obj)), dtype=np.float64)
            if regions:  # the colour contour where it decides, the nearest edge elsewhere
                image = maps.raw if maps.raw is not None else maps.image
                cached = self._posteriors.get(id(runs))
                if cached is None or cached[0] is not runs:  # colours at the rendered pose, once per outline
                    cached = self._posteriors[id(runs)] = (
                        runs,
                        colour_posterior(image, maps.origin, uv, normals, runs),
                    )
                offset, ok = match_regions(image, maps.origin, uv, normals, runs, min(radius, REGION_MAX_PX), cached[1])
                by_region = ok.copy()
                rest = ~ok
                if rest.any():
                    offset[rest], ok[rest] = match_edges(maps, uv[rest], normals[rest], radius)
            else:
                offset, ok = match_edges(maps, uv, normals, radius)
                by_region = np.zeros(len(ok), bool)
            rs.append(np.where(ok, -offset, 0.0))  # the edge lies at uv + offset * normal
            ws.append(ok.astype(np.float64))
            ks.append(by_region)
        if not rs:
            return np.zeros(0), np.zeros(0), np.zeros(0, bool)
        return np.concatenate(rs), np.concatenate(ws), np.concatenate(ks)

    def jacobian(self, T: F64, obs: list[Observation]) -> F64:
        """The Jacobian (N, 6) of :meth:`residuals` w.r.t. a small turn (rotation vector, about
        the model centre) and move (metres) in the world frame."""
        centre = T[:3, :3] @ self.centre_obj + T[:3, 3]
        Js = []
        for f, pts_obj, normals, cam, _s, _runs in obs:
            cam_T_world = invert_T(f.world_T_cam)
            duv_dpc = projection_jacobian(cam, self._points_cam(T, f, pts_obj))
            g = np.einsum("ni,nij->nj", normals, duv_dpc) @ cam_T_world[:3, :3]  # d r / d p_world (N, 3)
            q = pts_obj @ T[:3, :3].T + T[:3, 3] - centre
            Js.append(np.concatenate([np.cross(q, g), g], axis=1))  # d(w x q)/dw . g = q x g
        return np.concatenate(Js) if Js else np.zeros((0, 6))

    @staticmethod
    def _points_cam(T: F64, f: Frame, pts_obj: F64) -> F64:
        cam_T_obj = invert_T(f.world_T_cam) @ T
        return pts_obj @ cam_T_obj[:3, :3].T + cam_T_obj[:3, 3]

    def scores(self, T: F64, scale: float = 1.0) -> list[float]:
        """Mean outline-to-edge distance per frame, full-resolution pixels (truncated), measured
        at image ``scale`` (1: full resolution); with ``options.regions`` the colour contour
        stands for the edge where it decides."""
        obs = {id(item[0]): item for item in self.observations(T, scale)}
        out = []
        for f in self.frames:
            item = obs.get(id(f))
            if item is None:
                out.append(math.nan)
                continue
            s = item[4]
            r, w = self.residuals(T, [item], SCORE_TRUNCATE_PX * s, self.options.regions)
            d = np.where(w > 0, np.abs(r), SCORE_TRUNCATE_PX * s)
            out.append(float(np.minimum(d, SCORE_TRUNCATE_PX * s).mean() / s))
        return out
