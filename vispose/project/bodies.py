"""Moving bodies of a project: ``world_T_body`` per frame, from tag SLAM's trajectories.

An object mounted on a moving body (``body: NAME`` with ``body_T_obj`` in the objects file) has
the world pose ``world_T_body(frame) @ body_T_obj`` in each frame
(:meth:`vispose.project.model.AnnotationProject.world_T_obj`). ``vispose project new
--body-poses DIR`` reads every ``trajectory_<body>.tum`` in ``DIR`` (TUM rows ``stamp x y z qx
qy qz qw``, as ``vispose tagslam`` writes them; read by :func:`vispose.tagslam.tum.load_tum`).

A frame's stamp (:func:`frame_stamps_ns`): when every image file name's stem is a number, that
number (``1530733607.618506167.png`` or ``000012.png`` in seconds; a whole number of 16 digits or
more, as ROS tools name frames, in nanoseconds); otherwise the frame's index in the folder in
seconds (``12.000000000`` for the 13th frame), the stamp tag SLAM's image-folder outputs give a
frame (``tag_corners.txt``). Stamps match exactly (no interpolation): a frame without a row of
the body has no pose of it, and objects on that body get no label there (counted by export).
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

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
    h = hashlib.sha256()
    for path in trajectory_files(folder).values():
        h.update(f"{path.name}\t{hashlib.sha256(path.read_bytes()).hexdigest()}\n".encode())
    return h.hexdigest()


def _stem_stamp_ns(name: str) -> int | None:
    stem = Path(name).stem
    sec, dot, frac = stem.partition(".")
    if not sec.isdigit() or (dot and not frac.isdigit()):
        return None
    if not dot and len(sec) >= NANOSECOND_DIGITS:
        return int(sec)
    return int(sec) * _NS + int((frac + "0" * 9)[:9])


def frame_stamps_ns(frames: Sequence[str]) -> tuple[list[int], str]:
    """The stamp (integer nanoseconds) of each frame, and the rule used (``"file name"`` or
    ``"frame index"``; see the module docstring)."""
    named = [_stem_stamp_ns(f) for f in frames]
    if frames and all(s is not None for s in named) and len(set(named)) == len(named):
        return [int(s) for s in named if s is not None], "file name"
    return [i * _NS for i in range(len(frames))], "frame index"


@dataclass(frozen=True)
class BodyPoses:
    """What :func:`load_body_poses` read: ``poses[body][frame] = world_T_body``; per body the
    trajectory rows matching no frame (``unmatched``) and the frames it has no pose in
    (``missing``); ``rule``: how frames got their stamps."""

    poses: dict[str, dict[str, F64]]
    rule: str
    unmatched: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)

    def summary(self) -> list[str]:
        """One line per body: frames posed, frames without a pose, rows matching no frame."""
        lines = []
        for body, by_frame in self.poses.items():
            lines.append(
                f"body {body}: posed in {len(by_frame)} frames, no pose in {self.missing.get(body, 0)} "
                f"(objects on it get no label there), {self.unmatched.get(body, 0)} trajectory rows "
                f"match no frame (stamps by {self.rule})"
            )
        return lines


def load_body_poses(folder: str | Path, frames: Sequence[str]) -> BodyPoses:
    """``world_T_body`` of every body with a trajectory in ``folder``, per frame of ``frames``
    (the image file names in folder order). A non-finite pose or a trajectory none of whose
    stamps is a frame's is an error naming the file."""
    from vispose.tagslam.tum import format_stamp, load_tum

    stamps, rule = frame_stamps_ns(frames)
    frame_of = dict(zip(stamps, frames, strict=True))
    poses: dict[str, dict[str, F64]] = {}
    unmatched: dict[str, int] = {}
    missing: dict[str, int] = {}
    for body, path in trajectory_files(folder).items():
        rows = load_tum(path)
        by_frame: dict[str, F64] = {}
        for ns, world_T_body in rows.items():
            if not np.all(np.isfinite(world_T_body)):
                raise VisposeError(
                    f"stamp {format_stamp(ns)}: NaN, infinite or zero pose",
                    path=path,
                    hint="a TUM row is stamp x y z qx qy qz qw with a unit quaternion",
                )
            frame = frame_of.get(ns)
            if frame is not None:
                world_T_body.setflags(write=False)
                by_frame[frame] = world_T_body
        if rows and not by_frame:
            first = format_stamp(min(rows))
            raise VisposeError(
                f"none of the {len(rows)} stamps (first {first}) is a frame's stamp (frames are stamped by {rule}: "
                f"{format_stamp(stamps[0]) if stamps else 'no frames'} ...)",
                path=path,
                hint="give the trajectories tag SLAM wrote for this image folder",
            )
        poses[body] = {f: by_frame[f] for f in frames if f in by_frame}
        unmatched[body] = len(rows) - len(by_frame)
        missing[body] = len(frames) - len(by_frame)
    return BodyPoses(poses, rule, unmatched, missing)


__all__ = [
    "BodyPoses",
    "frame_stamps_ns",
    "load_body_poses",
    "sha256_trajectories",
    "trajectory_files",
]
