"""TUM trajectories: ``timestamp tx ty tz qx qy qz qw`` per line (what evo and the SLAM-evaluation
tools read). Time stamps are kept as integer nanoseconds and written with all nine decimals.

Beside a trajectory, its sigmas (:func:`save_sigmas`, ``trajectory_<body>_sigma.csv``): per
stamp the pose's marginal sigmas ``stamp,position_sigma_m,rotation_sigma_deg``, the roots of the
traces of its position and rotation covariances, as ``quality.csv`` gives each camera pose's
(:func:`pose_sigmas`), then ``cam_position_sigma_m,cam_rotation_sigma_deg``: those of the body's
pose seen from the camera (the image folder: ``cam_T_body``) or the camera rig (a bag:
``rig_T_body``) that saw it at that stamp, what a label on the body rests on (the camera's own
error cancels). An empty pair: not known there (a pose carried without being seen has no
camera-relative sigma). Files written before those two columns existed are read still
(:attr:`SigmaTable.cam` None)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vispose.errors import VisposeError
from vispose.io_utils import atomic_write, read_text
from vispose.tagslam.tagslam_config import parse_stamp_ns
from vispose.transforms import make_T, matrix_to_quat, quat_to_matrix
from vispose.typing import F64


def format_stamp(stamp_ns: int) -> str:
    """``1530733607618506167`` -> ``"1530733607.618506167"``."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return f"{sec}.{nsec:09d}"


def save_tum(path: str | Path, world_T_body: Mapping[int, F64]) -> None:
    """Write ``{stamp_ns: world_T_body}`` in stamp order (quaternion sign: qw >= 0)."""
    with atomic_write(Path(path)) as f:
        for ns in sorted(world_T_body):
            T = world_T_body[ns]
            q = matrix_to_quat(T[:3, :3])  # w, x, y, z
            if q[0] < 0:
                q = -q
            t = T[:3, 3]
            f.write(
                f"{format_stamp(ns)} {t[0]:.9f} {t[1]:.9f} {t[2]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f} {q[0]:.9f}\n"
            )


#: The first columns of a trajectory's sigma file (:func:`save_sigmas`): the world pose's sigmas.
SIGMA_HEADER = ("stamp", "position_sigma_m", "rotation_sigma_deg")
#: Its last two: the sigmas of the pose seen from the camera (rig) that saw it.
CAM_SIGMA_COLUMNS = ("cam_position_sigma_m", "cam_rotation_sigma_deg")


def sigma_path(tum_path: str | Path) -> Path:
    """``trajectory_<body>_sigma.csv`` beside ``trajectory_<body>.tum``."""
    p = Path(tum_path)
    return p.with_name(f"{p.stem}_sigma.csv")


def pose_sigmas(cov: F64) -> tuple[float, float]:
    """``(position sigma m, rotation sigma deg)`` of a pose covariance (6, 6: rotation, then
    position): the roots of the traces of its two diagonal blocks."""
    c = np.asarray(cov, dtype=np.float64)
    return float(np.sqrt(np.trace(c[3:, 3:]))), float(np.degrees(np.sqrt(np.trace(c[:3, :3]))))


def _cells(cov: F64 | None) -> str:
    if cov is None:
        return ","
    pos, rot = pose_sigmas(cov)
    return f"{pos:.6g},{rot:.6g}"


def save_sigmas(path: str | Path, cov: Mapping[int, F64], cam_cov: Mapping[int, F64] | None = None) -> None:
    """Write ``{stamp_ns: covariance (6, 6)}`` of the world poses and, with ``cam_cov``, of the
    poses seen from the camera (rig) as ``stamp,position_sigma_m,rotation_sigma_deg`` (and
    ``cam_position_sigma_m,cam_rotation_sigma_deg``) rows in stamp order (:func:`pose_sigmas`),
    one per stamp of either; a pair a stamp has no covariance of is left empty."""
    header = SIGMA_HEADER + (CAM_SIGMA_COLUMNS if cam_cov is not None else ())
    with atomic_write(Path(path)) as f:
        f.write(",".join(header) + "\n")
        for ns in sorted(set(cov) | set(cam_cov or {})):
            row = f"{format_stamp(ns)},{_cells(cov.get(ns))}"
            if cam_cov is not None:
                row += f",{_cells(cam_cov.get(ns))}"
            f.write(row + "\n")


@dataclass(frozen=True)
class SigmaTable:
    """A trajectory's sigma file (:func:`load_sigmas`): ``{stamp_ns: (position sigma m, rotation
    sigma deg)}`` of the world poses (``world``) and of the poses seen from the camera (rig)
    (``cam``; None: a file without those columns, written before they existed); a stamp whose
    pair is empty is absent from that mapping."""

    world: dict[int, tuple[float, float]]
    cam: dict[int, tuple[float, float]] | None


def _pair(row: dict[str, str], columns: tuple[str, str], path: str | Path, lineno: int) -> tuple[float, float] | None:
    """The two sigmas of ``columns`` in ``row`` (None: both empty)."""
    pos_text, rot_text = row.get(columns[0], ""), row.get(columns[1], "")
    if pos_text == "" and rot_text == "":
        return None
    try:
        pos, rot = float(pos_text), float(rot_text)
    except ValueError:
        raise VisposeError(
            f"expected {','.join(SIGMA_HEADER + CAM_SIGMA_COLUMNS)} (seconds.nanoseconds, then pairs of"
            f" numbers, a pair empty where unknown); {columns[0]},{columns[1]} read {pos_text!r},{rot_text!r}",
            path=path,
            line=lineno,
        ) from None
    if not (pos >= 0 and rot >= 0 and np.isfinite(pos) and np.isfinite(rot)):
        raise VisposeError("sigmas must be finite and not negative", path=path, line=lineno)
    return pos, rot


def load_sigmas(path: str | Path) -> SigmaTable:
    """:func:`save_sigmas`' file; a stamp that is not seconds.nanoseconds or a sigma that is
    negative, not a number, or one of a pair without the other is an error naming the line."""
    from vispose.io_utils import read_csv_table

    columns, rows = read_csv_table(path, "trajectory sigma file", required=SIGMA_HEADER)
    has_cam = all(c in columns for c in CAM_SIGMA_COLUMNS)
    world: dict[int, tuple[float, float]] = {}
    cam: dict[int, tuple[float, float]] = {}
    for lineno, row in rows:
        try:
            ns = parse_stamp_ns(row["stamp"])
        except ValueError:
            raise VisposeError(
                f"stamp {row['stamp']!r} is not seconds.nanoseconds", path=path, line=lineno, hint="e.g. 12.000000000"
            ) from None
        w = _pair(row, ("position_sigma_m", "rotation_sigma_deg"), path, lineno)
        if w is not None:
            world[ns] = w
        c = _pair(row, CAM_SIGMA_COLUMNS, path, lineno) if has_cam else None
        if c is not None:
            cam[ns] = c
    return SigmaTable(world, cam if has_cam else None)


def load_tum(path: str | Path) -> dict[int, F64]:
    """``{stamp_ns: world_T_body}`` from a TUM file (``#`` lines skipped)."""
    p = Path(path)
    out: dict[int, F64] = {}
    for n, line in enumerate(read_text(p, "TUM trajectory").splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        try:
            if len(parts) != 8:
                raise ValueError
            ns = parse_stamp_ns(parts[0])
            x, y, z, qx, qy, qz, qw = (float(v) for v in parts[1:])
        except ValueError:
            raise VisposeError(
                "expected 'timestamp tx ty tz qx qy qz qw'", path=p, line=n, hint="a TUM trajectory line"
            ) from None
        q = np.array([qw, qx, qy, qz])
        out[ns] = make_T(quat_to_matrix(q / np.linalg.norm(q)), [x, y, z])
    return out


__all__ = [
    "CAM_SIGMA_COLUMNS",
    "SIGMA_HEADER",
    "SigmaTable",
    "format_stamp",
    "load_sigmas",
    "load_tum",
    "pose_sigmas",
    "save_sigmas",
    "save_tum",
    "sigma_path",
]
