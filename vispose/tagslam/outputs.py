"""Files tag SLAM writes to OUTDIR (all atomically).

* ``camera_poses.csv``: ``image,x,y,z,qw,qx,qy,qz`` (``world_T_cam``, qw >= 0), read by ``vispose annotate``;
* ``quality.csv``: one row per frame (:data:`~vispose.tagslam.quality.QUALITY_HEADER`);
* ``poses.yaml``: TagSLAM's layout, one static body ``tag_map`` holding every mapped tag with
  ``pose`` {position, rotation (rotation vector), position_noise, rotation_noise} in TagSLAM's tag
  frame; loadable again as known tags (:func:`vispose.tagslam.config.load_tags_config`);
* ``tag_corners.txt``: ``time_stamp tagid cameraid corner u v`` (TagSLAM's columns; the time
  stamp is the frame index);
* ``error_map.txt``: ``optimizer_err time_stamp factor_name``, one line per tag observation
  (its four corner factors summed) and per tag prior.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from vispose.camera import CameraModel
from vispose.io_utils import atomic_write, save_yaml
from vispose.poses import save_pose_csv
from vispose.tagslam.quality import QUALITY_HEADER, FrameQuality
from vispose.tagslam.tag_model import TAGSLAM_T_APRILTAG
from vispose.transforms import matrix_to_rotvec
from vispose.typing import F64


def _fmt(x: float, digits: int = 6) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}g}"


def write_quality_csv(path: Path, quality: list[FrameQuality]) -> None:
    with atomic_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(QUALITY_HEADER)
        for q in quality:
            w.writerow(
                [
                    q.image,
                    q.n_tags,
                    _fmt(q.rms_px, 4),
                    _fmt(q.max_px, 4),
                    int(q.single_tag),
                    int(q.ambiguous),
                    int(q.interpolated),
                    _fmt(q.position_sigma_m, 4),
                    _fmt(q.rotation_sigma_deg, 4),
                    q.flag,
                ]
            )


def xyz_dict(v: F64) -> dict[str, float]:
    """``{x, y, z}`` of a 3-vector as TagSLAM's files write it (9 significant digits)."""
    return {a: 0.0 if abs(float(x)) < 1e-15 else float(f"{float(x):.9g}") for a, x in zip("xyz", v)}


def tag_map_document(
    world_T_tag: dict[int, F64], sizes: dict[int, float], tag_cov: dict[int, F64], default_size: float | None = None
) -> dict[str, Any]:
    """The ``poses.yaml`` mapping (TagSLAM ``bodies:`` layout, TagSLAM tag frame)."""
    tags = []
    for t in sorted(world_T_tag):
        T = world_T_tag[t] @ TAGSLAM_T_APRILTAG  # our tag frame -> TagSLAM's
        cov = tag_cov.get(t)
        if cov is not None and np.all(np.isfinite(np.diag(cov))):
            sd = np.sqrt(np.maximum(np.diag(cov), 1e-18))
            rn, pn = sd[:3], sd[3:]
        else:
            rn, pn = np.full(3, 1e-2), np.full(3, 1e-2)
        tags.append(
            {
                "id": int(t),
                "size": float(sizes[t]),
                "pose": {
                    "position": xyz_dict(T[:3, 3]),
                    "rotation": xyz_dict(matrix_to_rotvec(T[:3, :3])),
                    "position_noise": xyz_dict(pn),
                    "rotation_noise": xyz_dict(rn),
                },
            }
        )
    zero, tiny = np.zeros(3), np.full(3, 1e-6)
    body: dict[str, Any] = {
        "is_static": True,
        "type": "simple",
        "pose": {
            "position": xyz_dict(zero),
            "rotation": xyz_dict(zero),
            "position_noise": xyz_dict(tiny),
            "rotation_noise": xyz_dict(tiny),
        },
        "tags": tags,
    }
    if default_size is not None:
        body["default_tag_size"] = float(default_size)
    return {"bodies": [{"tag_map": body}]}


def write_outputs(out: Path, result: Any, camera: CameraModel) -> None:
    """Write every output file of a :class:`~vispose.tagslam.api.TagSlamResult` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    save_pose_csv(out / "camera_poses.csv", result.world_T_cam)
    write_quality_csv(out / "quality.csv", result.quality)
    doc = tag_map_document(result.world_T_tag, result.tag_sizes, result.tag_cov)
    save_yaml(out / "poses.yaml", doc, header="# tag map written by vispose tagslam (TagSLAM layout and tag frame)\n")
    obs = result.observations
    # no header line in either file: TagSLAM writes none and its tools (make_squash.py) parse every
    # line as numbers; the columns are documented in docs/tagslam.md
    with atomic_write(out / "tag_corners.txt") as f:
        for i in range(len(obs)):
            for k in range(4):
                u, v = obs.corners_uv[i, k]
                f.write(f"{int(obs.frame[i])} {int(obs.tag[i])} 0 {k} {u:.3f} {v:.3f}\n")
    g = result.graph
    with atomic_write(out / "error_map.txt") as f:
        for t, err in sorted(g.prior_error.items()):
            f.write(f"{err:.3f} 0 app:tag:{t}\n")
        for i in range(len(obs)):
            if not g.used[i]:
                continue
            fr, t = int(obs.frame[i]), int(obs.tag[i])
            err = float(g.obs_error[i]) if g.obs_error is not None else float("nan")
            f.write(f"{err:.3f} {fr} proj:cam0-tag:{t},t:{fr}\n")


__all__ = ["tag_map_document", "write_outputs", "write_quality_csv", "xyz_dict"]
