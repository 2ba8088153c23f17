"""A body trajectory against a reference one (TagSLAM's ``/tagslam/odom/body_<name>``), stamp by stamp.

What is compared: every stamp of the reference (integer nanoseconds of the odometry header) is
looked up in ours (``{stamp_ns: map_T_body}``, e.g. a ``trajectory_<body>.tum``); the share
found is ``posed``; at those stamps the position difference ``|t_ours - t_ref|`` (m) and the
angle of ``R_ours^T R_ref`` (rad). Where the map frame is free (no body of the config has a
pose prior) ours is first moved by the rigid transform (rotation and translation, no scale:
Kabsch/Umeyama on the positions of the common stamps) that best fits the reference; otherwise
no alignment: the config fixes the map frame for both.

The done-when of issue #26 (:data:`DONE_WHEN`): posed >= 98 %, median position <= 10 mm,
median angle <= 0.5 degrees, for every reference body.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vispose.tagslam.bag import load_bag_odometry
from vispose.tagslam.tagslam_config import TagslamConfig
from vispose.transforms import rigid_fit, rotation_angle
from vispose.typing import F64

#: (posed share, median position m, median angle degrees) a trajectory must reach
DONE_WHEN = (0.98, 0.010, 0.5)


@dataclass(frozen=True)
class TrajectoryComparison:
    """``n_ref`` reference stamps, ``n_common`` of them in ours; position (m) and angle (degrees)
    differences at the common stamps; ``aligned``: ours was rigidly aligned first."""

    n_ref: int
    n_common: int
    position_m: F64
    angle_deg: F64
    aligned: bool

    @property
    def posed(self) -> float:
        return self.n_common / self.n_ref if self.n_ref else 0.0

    def figures(self) -> dict[str, float | int | bool | None]:
        """The figures as JSON numbers (mm, degrees; ``None`` where no stamp is common)."""

        def stat(v: F64, q: float, scale: float) -> float | None:
            return round(float(np.percentile(v, q)) * scale, 4) if v.size else None

        return {
            "ref_stamps": self.n_ref,
            "posed_stamps": self.n_common,
            "posed_pct": round(100.0 * self.posed, 2),
            "pos_median_mm": stat(self.position_m, 50, 1e3),
            "pos_p95_mm": stat(self.position_m, 95, 1e3),
            "ang_median_deg": stat(self.angle_deg, 50, 1.0),
            "ang_p95_deg": stat(self.angle_deg, 95, 1.0),
            "aligned": self.aligned,
        }

    def passes(self) -> bool:
        posed, pos, ang = DONE_WHEN
        if self.position_m.size == 0:
            return False
        return bool(self.posed >= posed and np.median(self.position_m) <= pos and np.median(self.angle_deg) <= ang)


def compare_trajectories(ours: Mapping[int, F64], ref: Mapping[int, F64], align: bool) -> TrajectoryComparison:
    """Ours against the reference at the reference's stamps (module docstring); ``align``: rigid
    alignment of ours onto the reference first (needs 3 common stamps, else none is done)."""
    common = [s for s in sorted(ref) if s in ours]
    A = np.array([ours[s] for s in common]).reshape(-1, 4, 4)
    B = np.array([ref[s] for s in common]).reshape(-1, 4, 4)
    aligned = bool(align and len(common) >= 3)
    if aligned:
        ref_T_ours = rigid_fit(A[:, :3, 3], B[:, :3, 3])
        A = ref_T_ours @ A
    pos = np.linalg.norm(A[:, :3, 3] - B[:, :3, 3], axis=1) if common else np.zeros(0)
    ang = np.degrees([float(rotation_angle(a[:3, :3], b[:3, :3])) for a, b in zip(A, B)])
    return TrajectoryComparison(len(ref), len(common), pos, np.asarray(ang, dtype=np.float64), aligned)


def map_frame_free(cfg: TagslamConfig) -> bool:
    """No body of the config has a pose prior: the map frame is only fixed up to a rigid motion."""
    return all(b.pose is None for b in cfg.bodies)


def load_reference_trajectories(path: str | Path) -> dict[str, dict[int, F64]]:
    """``{body: {stamp_ns: map_T_body}}`` of every ``/tagslam/odom/body_<body>`` in a bag."""
    return {
        body: {int(s): T for s, T in zip(stamps, poses)} for body, (stamps, poses) in load_bag_odometry(path).items()
    }


__all__ = [
    "DONE_WHEN",
    "TrajectoryComparison",
    "compare_trajectories",
    "load_reference_trajectories",
    "map_frame_free",
]
