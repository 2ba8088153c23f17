"""Moving bodies of a project: ``world_T_body`` per frame, from tag SLAM's trajectories.

An object mounted on a moving body (``body: NAME`` with ``body_T_obj`` in the objects file) has
the world pose ``world_T_body(frame) @ body_T_obj`` in each frame
(:meth:`vispose.project.model.AnnotationProject.world_T_obj`). ``vispose project new
--body-poses DIR`` reads every ``trajectory_<body>.tum`` in ``DIR`` (TUM rows ``stamp x y z qx
qy qz qw``, as ``vispose tagslam`` writes them; read by :func:`vispose.tagslam.tum.load_tum`).

A frame's stamp (:func:`stamp_rules`), by the first of these rules that matches the most rows of
a trajectory: its image file name's stem, when every stem is a number (``000012.png`` or
``1530733607.618506167.png`` in seconds; a whole number of 16 digits or more, as ROS tools name
frames, in nanoseconds); its index in the folder in seconds (``12.000000000`` for the 13th
frame); its index as a whole number of nanoseconds (``0.000000012``: tag SLAM's image-folder
outputs stamp a frame by its index, as ``tag_corners.txt`` does). Stamps match exactly (no
interpolation): a frame without a row of the body has no pose of it, and objects on that body
get no label there (counted by export).

Beside a trajectory, ``trajectory_<body>_sigma.csv`` (as ``vispose tagslam`` writes it,
:func:`vispose.tagslam.tum.save_sigmas`) gives each pose's position and rotation sigmas; matched
to frames by the same rule, they are :attr:`BodyPoses.cov` (spread evenly over the axes, as the
camera sigmas of ``quality.csv`` are: :func:`vispose.project.uncertainty.camera_covariance`), the
body's share of the label uncertainty of an object mounted on it. Without that file the body's
poses count as exact and the label uncertainty of objects on it is not given.
"""

from __future__ import annotations

import hashlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.io_utils import not_a_file_error
from vispose.typing import F64

TRAJECTORY_PREFIX = "trajectory_"
TRAJECTORY_SUFFIX = ".tum"
#: A whole-number stem with at least this many digits is a stamp in nanoseconds.
NANOSECOND_DIGITS = 16
_NS = 1_000_000_000


def trajectory_files(folder: str | Path) -> dict[str, Path]:
    """``{body: path}`` of the ``trajectory_<body>.tum`` files in ``folder`` (name order)."""
    root = Path(folder)
    if not root.is_dir():
        raise not_a_file_error(root, "body poses folder", folder=True)
    out = {
        p.name[len(TRAJECTORY_PREFIX) : -len(TRAJECTORY_SUFFIX)]: p
        for p in sorted(root.iterdir())
        if p.is_file() and p.name.startswith(TRAJECTORY_PREFIX) and p.name.endswith(TRAJECTORY_SUFFIX)
    }
    out.pop("", None)
    if not out:
        raise VisposeError(
            "no trajectory_<body>.tum file in the body poses folder",
            path=root,
            hint="give the output folder of vispose tagslam for a sequence with a moving body",
        )
    return out


def sha256_trajectories(folder: str | Path) -> str:
    """Hex sha256 over the trajectory files of ``folder``: one ``name<TAB>sha256<LF>`` line each."""
    from vispose.tagslam.tum import sigma_path

    h = hashlib.sha256()
    for path in trajectory_files(folder).values():
        for p in (path, sigma_path(path)):  # a trajectory's sigma file, where there is one
            if p is path or p.is_file():
                h.update(f"{p.name}\t{hashlib.sha256(p.read_bytes()).hexdigest()}\n".encode())
    return h.hexdigest()


def _stem_stamp_ns(name: str) -> int | None:
    stem = Path(name).stem
    sec, dot, frac = stem.partition(".")
    if not sec.isdigit() or (dot and not frac.isdigit()):
        return None
    if not dot and len(sec) >= NANOSECOND_DIGITS:
        return int(sec)
    return int(sec) * _NS + int((frac + "0" * 9)[:9])


def stamp_rules(frames: Sequence[str]) -> list[tuple[str, list[int]]]:
    """``(rule, stamp of each frame in integer nanoseconds)`` of every rule that applies to these
    frames, in order of preference (see the module docstring)."""
    out = []
    named = [_stem_stamp_ns(f) for f in frames]
    if frames and all(s is not None for s in named) and len(set(named)) == len(named):
        out.append(("file name", [int(s) for s in named if s is not None]))
    out.append(("frame index", [i * _NS for i in range(len(frames))]))
    out.append(("frame index in nanoseconds", list(range(len(frames)))))
    return out


@dataclass(frozen=True)
class BodyPoses:
    """What :func:`load_body_poses` read: ``poses[body][frame] = world_T_body``; per body the
    trajectory rows matching no frame (``unmatched``), the frames it has no pose in
    (``missing``) and how frames got their stamps (``rule``)."""

    poses: dict[str, dict[str, F64]]
    rule: dict[str, str] = field(default_factory=dict)
    unmatched: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    #: ``cov[body][frame]``: the covariance (6, 6: rotation, position) of ``world_T_body`` from its
    #: sigma file; a body without one is absent, a frame without a row of it too
    cov: dict[str, dict[str, F64]] = field(default_factory=dict)

    def summary(self) -> list[str]:
        """One line per body: frames posed, frames without a pose, rows matching no frame."""
        lines = []
        for body, by_frame in self.poses.items():
            lines.append(
                f"body {body}: posed in {len(by_frame)} frames, no pose in {self.missing.get(body, 0)} "
                f"(objects on it get no label there), {self.unmatched.get(body, 0)} trajectory rows "
                f"match no frame (stamps by {self.rule.get(body, '-')})"
            )
        return lines


def load_body_poses(folder: str | Path, frames: Sequence[str]) -> BodyPoses:
    """``world_T_body`` of every body with a trajectory in ``folder``, per frame of ``frames``
    (the image file names in folder order). A non-finite pose or a trajectory none of whose
    stamps is a frame's is an error naming the file."""
    from vispose.project.uncertainty import camera_covariance
    from vispose.tagslam.tum import format_stamp, load_sigmas, load_tum, sigma_path

    rules = stamp_rules(frames)
    poses: dict[str, dict[str, F64]] = {}
    cov: dict[str, dict[str, F64]] = {}
    used: dict[str, str] = {}
    unmatched: dict[str, int] = {}
    missing: dict[str, int] = {}
    for body, path in trajectory_files(folder).items():
        rows = load_tum(path)
        for ns, world_T_body in rows.items():
            if not np.all(np.isfinite(world_T_body)):
                raise VisposeError(
                    f"stamp {format_stamp(ns)}: NaN, infinite or zero pose",
                    path=path,
                    hint="a TUM row is stamp x y z qx qy qz qw with a unit quaternion",
                )
            world_T_body.setflags(write=False)
        # the rule matching the most rows (the first of equals)
        rule, stamps = max(rules, key=lambda r: sum(1 for s in r[1] if s in rows))
        by_frame = {f: rows[s] for f, s in zip(frames, stamps, strict=True) if s in rows}
        if rows and not by_frame:
            first = format_stamp(min(rows))
            tried = "; ".join(f"by {r}: {format_stamp(st[0]) if st else '-'} ..." for r, st in rules)
            raise VisposeError(
                f"none of the {len(rows)} stamps (first {first}) is a frame's stamp (frames stamped {tried})",
                path=path,
                hint="give the trajectories tag SLAM wrote for this image folder",
            )
        poses[body] = by_frame
        sig = sigma_path(path)
        if sig.is_file():
            sigmas = load_sigmas(sig)
            pairs = ((f, sigmas.get(st)) for f, st in zip(frames, stamps, strict=True) if f in by_frame)
            cov[body] = {f: c for f, v in pairs if v is not None and (c := camera_covariance(*v)) is not None}
        used[body] = rule
        unmatched[body] = len(rows) - len(by_frame)
        missing[body] = len(frames) - len(by_frame)
    return BodyPoses(poses, used, unmatched, missing, cov)


def body_T_cam(project: Any, world_T_cam: Mapping[str, F64], body: str) -> dict[str, F64]:
    """``{frame: body_T_cam}``: the camera poses ``world_T_cam`` (by image name) in the frame of
    moving body ``body``, ``world_T_body(frame)^-1 @ world_T_cam``, for the frames the body is
    posed in (a pose solved against these is ``body_T_obj``)."""
    from vispose.transforms import invert_T

    out = {}
    for frame, T in world_T_cam.items():
        world_T_body = project.world_T_body(body, frame)
        if world_T_body is not None:
            out[frame] = invert_T(world_T_body) @ np.asarray(T, dtype=np.float64)
    return out


def click_poses(project: Any, inputs: Any, body: str | None) -> tuple[dict[str, F64], dict[str, F64] | None]:
    """The camera poses by image name a click solve of an object runs against, and their
    covariances: the ``world_T_cam`` (covariances None: tag SLAM's own, from ``quality.csv``), or
    for an object on moving body ``body`` each frame's ``body_T_cam`` (the solve is then of
    ``body_T_obj``, each frame's clicks through that frame's body pose) with the body pose's
    covariance added where tag SLAM wrote it (:func:`cameras_on_body`). ``inputs``: the project's
    opened inputs."""
    from vispose.project.uncertainty import camera_covariances

    poses = inputs.poses_by_name()
    if body is None:
        return poses, None
    ref = body_T_cam(project, poses, body)
    body_cov = load_body_poses(project.inputs.body_poses.path, inputs.sequence.frames).cov.get(body, {})
    return ref, cameras_on_body(ref, camera_covariances(inputs.quality), body_cov)


def cameras_on_body(
    body_T_cam: Mapping[str, F64], camera_cov: Mapping[str, F64], body_cov: Mapping[str, F64]
) -> dict[str, F64]:
    """Per frame, the covariance of the camera pose ``body_T_cam`` (a change ``(w_c, t_c)``
    about its centre, as :mod:`vispose.project.uncertainty` takes a camera's): the camera's own
    (``camera_cov``, tag SLAM's, spread evenly over the axes: the same in any frame) plus the
    body pose's (``body_cov``, a right perturbation ``(w_b, v_b)`` of ``world_T_body``), which
    turns the camera by ``-w_b`` and moves its centre ``c`` by ``c x w_b - v_b``. A click solve
    of ``body_T_obj`` with these counts both errors of each clicked frame."""
    from vispose.project.uncertainty import cross_matrix

    out = {}
    for frame, T in body_T_cam.items():
        C, B = camera_cov.get(frame), body_cov.get(frame)
        if C is None and B is None:
            continue
        total = np.zeros((6, 6)) if C is None else np.array(C, dtype=np.float64)
        if B is not None:
            A = -np.eye(6)
            A[3:, :3] = cross_matrix(np.asarray(T, dtype=np.float64)[:3, 3])
            total = total + A @ np.asarray(B, dtype=np.float64) @ A.T
        out[frame] = total
    return out


__all__ = [
    "BodyPoses",
    "body_T_cam",
    "cameras_on_body",
    "click_poses",
    "stamp_rules",
    "load_body_poses",
    "sha256_trajectories",
    "trajectory_files",
]
