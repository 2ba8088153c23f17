"""TagSLAM's camera files: ``cameras.yaml`` (several Kalibr-style cameras with ``rig_body`` and
``tagtopic``) and ``camera_poses.yaml`` (``rig_T_cam`` extrinsics with their 6x6 ``R``).

``camera_poses.yaml``: per camera ``pose: {position: {x,y,z}, rotation: {x,y,z}, R: [36]}``;
``rotation`` is a rotation vector, the pose maps camera points into the rig body, and ``R`` is
the upper-triangular square-root information matrix (GTSAM's ``noiseModel.Gaussian.SqrtInformation``)
over GTSAM's Pose3 tangent (rotation first, then translation). The intrinsics are read by the
project's calibration loader (:func:`vispose.camera.files.load_camera_file`), one entry at a time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vispose.camera import CameraModel
from vispose.io_utils import atomic_write
from vispose.keyed import FLOAT_TEXT, Keyed, load_yaml
from vispose.transforms import make_T, matrix_to_rotvec, rotvec_to_matrix
from vispose.typing import F64

#: The most cameras one rig (one cameras.yaml) may have.
MAX_RIG_CAMERAS = 64


@dataclass(frozen=True)
class RigCamera:
    name: str
    camera: CameraModel
    rig_body: str
    tagtopic: str


@dataclass(frozen=True)
class Extrinsic:
    """``rig_T_cam`` and the square-root information ``R`` (6x6, rotation first) of its prior."""

    rig_T_cam: F64
    sqrt_info: F64

    @property
    def sigmas(self) -> F64:
        """Marginal sigmas (rotation rad x3, position m x3) implied by ``R``."""
        cov = np.linalg.inv(self.sqrt_info.T @ self.sqrt_info)
        return np.sqrt(np.maximum(np.diag(cov), 0.0))


def load_rig_cameras(path: str | Path) -> list[RigCamera]:
    """Every camera entry of a TagSLAM ``cameras.yaml`` in file order; each needs ``rig_body``
    and ``tagtopic`` (TagSLAM's keys)."""
    from vispose.camera.files import load_camera_file

    p = Path(path)
    doc = load_yaml(p, "cameras file")
    first = load_camera_file(p)
    if len(first.entries) > MAX_RIG_CAMERAS:
        raise doc.fail(
            f"{len(first.entries)} cameras: a rig of more than {MAX_RIG_CAMERAS} is not supported",
            "list the cameras of one rig, each with its own tagtopic",
        )
    out = []
    for name in first.entries:
        entry = doc[name]
        if not entry.is_map:
            continue
        hint = "TagSLAM cameras need rig_body and tagtopic"
        body, topic = entry["rig_body"].str(hint=hint), entry["tagtopic"].str(hint=hint)
        out.append(RigCamera(name, load_camera_file(p, name).camera, body, topic))
    if not out:
        raise doc.fail("no camera entry", "expected cam0: {intrinsics, ..., rig_body, tagtopic}")
    return out


def _numbers(node: Keyed) -> F64:
    """``R``'s 36 numbers; YAML 1.1 reads ``1.0e6`` (no exponent sign) as text, yaml-cpp (TagSLAM)
    as a number, so such text is taken when it is a plain decimal number."""
    raw = node.value if isinstance(node.value, list) else []
    fixed = [float(v) if isinstance(v, str) and FLOAT_TEXT.match(v.strip()) else v for v in raw]
    return Keyed(fixed if raw else node.value, node.path, node.key).floats(36, what="R: 36 numbers (6x6)")


def load_camera_poses(path: str | Path) -> dict[str, Extrinsic]:
    """``{camera: Extrinsic}`` from a TagSLAM ``camera_poses.yaml``."""
    p = Path(path)
    doc = load_yaml(p, "camera poses file")
    out = {}
    for name, entry in doc.map(what="a mapping of cameras (cam0: {pose: {position, rotation, R}})").items():
        pose = entry["pose"]
        pose.map()
        t = np.array([pose["position"][a].float(0.0) for a in "xyz"])
        rv = np.array([pose["rotation"][a].float(0.0) for a in "xyz"])
        if "R" in pose:
            sqrt_info = _numbers(pose["R"]).reshape(6, 6)
            if abs(np.linalg.det(sqrt_info)) == 0.0:
                raise pose["R"].fail("R is singular", "a 6x6 square-root information matrix")
        else:
            sqrt_info = np.eye(6) * 1e3  # TagSLAM's default: 1 mm / 1 mrad
        out[str(name)] = Extrinsic(make_T(rotvec_to_matrix(rv), t), sqrt_info)
    return out


def camera_poses_text(extrinsics: dict[str, Extrinsic]) -> str:
    """The ``camera_poses.yaml`` text, in TagSLAM's layout."""
    lines = []
    for name, ex in extrinsics.items():
        t, rv = ex.rig_T_cam[:3, 3], matrix_to_rotvec(ex.rig_T_cam[:3, :3])
        lines += [f"{name}:", "  pose:", "    position:"]
        lines += [f"      {a}: {v:.8f}" for a, v in zip("xyz", t)]
        lines.append("    rotation:")
        lines += [f"      {a}: {v:.8f}" for a, v in zip("xyz", rv)]
        rows = [", ".join(f"{v:.8f}" for v in ex.sqrt_info[i]) for i in range(6)]
        lines.append("    R:")
        lines.append("      [ " + ", \n        ".join(rows) + " ]")
    return "\n".join(lines) + "\n"


def save_camera_poses(path: str | Path, extrinsics: dict[str, Extrinsic]) -> None:
    with atomic_write(Path(path)) as f:
        f.write(camera_poses_text(extrinsics))


def sqrt_info_from_cov(cov: F64) -> F64:
    """Upper-triangular ``R`` with ``R^T R = cov^-1`` (what TagSLAM writes)."""
    info = np.linalg.inv(0.5 * (cov + cov.T))
    L = np.linalg.cholesky(0.5 * (info + info.T))
    return np.asarray(L.T)


__all__ = [
    "MAX_RIG_CAMERAS",
    "Extrinsic",
    "RigCamera",
    "camera_poses_text",
    "load_camera_poses",
    "load_rig_cameras",
    "save_camera_poses",
    "sqrt_info_from_cov",
]
