"""TUM trajectories: ``timestamp tx ty tz qx qy qz qw`` per line (what evo and the SLAM-evaluation
tools read). Time stamps are kept as integer nanoseconds and written with all nine decimals.

Beside a trajectory, its sigmas (:func:`save_sigmas`, ``trajectory_<body>_sigma.csv``): per
stamp the pose's marginal sigmas ``stamp,position_sigma_m,rotation_sigma_deg``, the roots of the
traces of its position and rotation covariances, as ``quality.csv`` gives each camera pose's
(:func:`pose_sigmas`)."""

from __future__ import annotations

from collections.abc import Mapping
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


#: The header of a trajectory's sigma file (:func:`save_sigmas`).
SIGMA_HEADER = ("stamp", "position_sigma_m", "rotation_sigma_deg")


def sigma_path(tum_path: str | Path) -> Path:
    """``trajectory_<body>_sigma.csv`` beside ``trajectory_<body>.tum``."""
    p = Path(tum_path)
    return p.with_name(f"{p.stem}_sigma.csv")


def pose_sigmas(cov: F64) -> tuple[float, float]:
    """``(position sigma m, rotation sigma deg)`` of a pose covariance (6, 6: rotation, then
    position): the roots of the traces of its two diagonal blocks."""
    c = np.asarray(cov, dtype=np.float64)
    return float(np.sqrt(np.trace(c[3:, 3:]))), float(np.degrees(np.sqrt(np.trace(c[:3, :3]))))


def save_sigmas(path: str | Path, cov: Mapping[int, F64]) -> None:
    """Write ``{stamp_ns: covariance (6, 6)}`` as ``stamp,position_sigma_m,rotation_sigma_deg``
    rows in stamp order (:func:`pose_sigmas`)."""
    with atomic_write(Path(path)) as f:
        f.write(",".join(SIGMA_HEADER) + "\n")
        for ns in sorted(cov):
            pos, rot = pose_sigmas(cov[ns])
            f.write(f"{format_stamp(ns)},{pos:.6g},{rot:.6g}\n")


def load_sigmas(path: str | Path) -> dict[int, tuple[float, float]]:
    """``{stamp_ns: (position sigma m, rotation sigma deg)}`` of :func:`save_sigmas`' file; a
    stamp that is not seconds.nanoseconds or a sigma that is negative or not a number is an
    error naming the line."""
    from vispose.io_utils import read_csv_table

    _, rows = read_csv_table(path, "trajectory sigma file", required=SIGMA_HEADER)
    out: dict[int, tuple[float, float]] = {}
    for lineno, row in rows:
        try:
            ns = parse_stamp_ns(row["stamp"])
            pos, rot = float(row["position_sigma_m"]), float(row["rotation_sigma_deg"])
        except ValueError:
            raise VisposeError(
                "expected stamp,position_sigma_m,rotation_sigma_deg (seconds.nanoseconds, two numbers)",
                path=path,
                line=lineno,
            ) from None
        if not (pos >= 0 and rot >= 0 and np.isfinite(pos) and np.isfinite(rot)):
            raise VisposeError("sigmas must be finite and not negative", path=path, line=lineno)
        out[ns] = (pos, rot)
    return out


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
    "SIGMA_HEADER",
    "format_stamp",
    "load_sigmas",
    "load_tum",
    "pose_sigmas",
    "save_sigmas",
    "save_tum",
    "sigma_path",
]
