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
:func:`vispose.tagslam.tum.save_sigmas`) gives each pose's position and rotation sigmas, of the
world pose and of the pose seen from the camera (rig) that saw it; matched to frames by the same
rule, they are :attr:`BodyPoses.cov` and :attr:`BodyPoses.cam_cov` (spread evenly over the axes,
as the camera sigmas of ``quality.csv`` are: :func:`vispose.project.uncertainty.camera_covariance`),
the body's share of the label uncertainty of an object mounted on it. Without that file the
body's poses count as exact and the label uncertainty of objects on it is not given.

The one rule for weakly held poses (``project new --max-body-sigma MM DEG``, default
:data:`MAX_BODY_SIGMAS`): a pose whose 1-sigma position or rotation seen from the camera is
above the limit leaves its frame without a pose of the body (a label resting on it would not be
within twice that of the truth), named with its sigmas in :meth:`BodyPoses.summary`; a pose with
no such sigma (carried without being seen) likewise. A sigma file without the camera-relative
columns (written before they existed) is judged by its world sigmas (they hold the camera's
error too: more is dropped), said so; without a sigma file, or one holding no sigma of a posed
frame (tag SLAM run with ``--no-covariances``), nothing is judged, said so.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from vispose.errors import VisposeError
from vispose.io_utils import not_a_file_error
from vispose.project.uncertainty import PoseUncertainty, cross_matrix
from vispose.typing import F64

TRAJECTORY_PREFIX = "trajectory_"
TRAJECTORY_SUFFIX = ".tum"
#: A whole-number stem with at least this many digits is a stamp in nanoseconds.
NANOSECOND_DIGITS = 16
_NS = 1_000_000_000
#: The default limit (m, rad; 1 sigma seen from the camera) above which a body's pose is dropped:
#: half the 2 mm / 0.5 deg a label on the body should be within.
MAX_BODY_SIGMAS = (0.001, math.radians(0.25))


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
    (``missing``, the dropped ones included) and how frames got their stamps (``rule``)."""

    poses: dict[str, dict[str, F64]]
    rule: dict[str, str] = field(default_factory=dict)
    unmatched: dict[str, int] = field(default_factory=dict)
    missing: dict[str, int] = field(default_factory=dict)
    #: ``cov[body][frame]``: the covariance (6, 6: rotation, position) of ``world_T_body`` from its
    #: sigma file; a body without one is absent, a frame without a row of it too
    cov: dict[str, dict[str, F64]] = field(default_factory=dict)
    #: ``cam_cov[body][frame]``: the covariance of the body's pose seen from the camera (rig)
    #: that saw it, the same way; a body whose sigma file lacks those columns is absent
    cam_cov: dict[str, dict[str, F64]] = field(default_factory=dict)
    #: ``dropped[body][frame] = (position sigma m, rotation sigma deg)`` (nan: none): the poses
    #: held worse than ``limits`` (see the module docstring), not in ``poses``
    dropped: dict[str, dict[str, tuple[float, float]]] = field(default_factory=dict)
    #: per body, what the rule judged: "seen from the camera", "world", "" (no sigma file) or
    #: "empty" (a sigma file without a sigma of any posed frame: nothing judged)
    judged: dict[str, str] = field(default_factory=dict)
    limits: tuple[float, float] | None = None

    def summary(self) -> list[str]:
        """One line per body: frames posed, frames without a pose, rows matching no frame, and
        the poses dropped as weakly held, each named with its sigmas."""
        lines = []
        for body, by_frame in self.poses.items():
            line = (
                f"body {body}: posed in {len(by_frame)} frames, no pose in {self.missing.get(body, 0)} "
                f"(objects on it get no label there), {self.unmatched.get(body, 0)} trajectory rows "
                f"match no frame (stamps by {self.rule.get(body, '-')})"
            )
            lines.append(line + self._rule_text(body))
        return lines

    def _rule_text(self, body: str) -> str:
        """The rule's part of a body's summary line (empty without a limit)."""
        if self.limits is None:
            return "; every pose kept, however weakly held (--max-body-sigma 0 0)"
        limit = limit_text(self.limits)
        judged = self.judged.get(body, "")
        if judged in ("", "empty"):
            why = f"no trajectory_{body}_sigma.csv" if not judged else f"trajectory_{body}_sigma.csv has no sigma of"
            why += "" if not judged else " any posed frame (tag SLAM run with --no-covariances?)"
            return f"; {why}: its poses kept unjudged (--max-body-sigma {limit} not applied)"
        dropped = self.dropped.get(body, {})
        what = (
            "seen from the camera"
            if judged == "seen from the camera"
            else "of the world pose: the sigma file has no cam_position_sigma_m column (tag SLAM of an older"
            " version; run it again for the sigmas seen from the camera)"
        )
        each = ", ".join(
            f"{f} ({1e3 * p:.2f} mm, {r:.2f} deg)" if p == p else f"{f} (no sigma)" for f, (p, r) in dropped.items()
        )
        return f"; {len(dropped)} dropped as held worse than {limit} (1 sigma {what}; --max-body-sigma)" + (
            f": {each}" if each else ""
        )


def limit_text(limits: tuple[float, float]) -> str:
    """``"1 mm / 0.25 deg"`` of a limit in metres and radians."""
    return f"{1e3 * limits[0]:g} mm / {math.degrees(limits[1]):g} deg"


def body_sigma_limits(mm: float, deg: float) -> tuple[float, float] | None:
    """``--max-body-sigma MM DEG`` in metres and radians; ``0 0``: None (every pose kept)."""
    mm, deg = float(mm), float(deg)
    if mm == 0 and deg == 0:
        return None
    if not (mm > 0 and deg > 0 and math.isfinite(mm) and math.isfinite(deg)):
        raise VisposeError(
            f"--max-body-sigma {mm:g} {deg:g}: both must be positive numbers",
            hint="e.g. 1 0.25 (1 sigma seen from the camera: half of 2 mm / 0.5 deg), or 0 0 to keep every pose",
        )
    return mm / 1e3, math.radians(deg)


def _sigma_covariances(
    sig: Path, frames: Sequence[str], stamps: Sequence[int], by_frame: Mapping[str, F64]
) -> tuple[dict[str, F64], dict[str, F64] | None]:
    """The world and camera-relative covariances per posed frame from a sigma file (the second
    None: the file has no camera-relative columns)."""
    from vispose.project.uncertainty import camera_covariance
    from vispose.tagslam.tum import load_sigmas

    table = load_sigmas(sig)

    def per_frame(sigmas: Mapping[int, tuple[float, float]]) -> dict[str, F64]:
        pairs = ((f, sigmas.get(st)) for f, st in zip(frames, stamps, strict=True) if f in by_frame)
        return {f: c for f, v in pairs if v is not None and (c := camera_covariance(*v)) is not None}

    return per_frame(table.world), None if table.cam is None else per_frame(table.cam)


def weak_poses(
    frames: Sequence[str], cov: Mapping[str, F64], limits: tuple[float, float]
) -> dict[str, tuple[float, float]]:
    """``{frame: (position sigma m, rotation sigma deg)}`` of the ``frames`` whose covariance in
    ``cov`` is above ``limits`` (m, rad; 1 sigma) or missing (nan, nan)."""
    from vispose.tagslam.tum import pose_sigmas

    out = {}
    for f in frames:
        pos, rot_deg = pose_sigmas(cov[f]) if f in cov else (math.nan, math.nan)
        if not (pos <= limits[0] and math.radians(rot_deg) <= limits[1]):
            out[f] = (pos, rot_deg)
    return out


def load_body_poses(
    folder: str | Path, frames: Sequence[str], limits: tuple[float, float] | None = MAX_BODY_SIGMAS
) -> BodyPoses:
    """``world_T_body`` of every body with a trajectory in ``folder``, per frame of ``frames``
    (the image file names in folder order), without the poses held worse than ``limits`` (m, rad;
    None: every pose kept; see the module docstring). A non-finite pose or a trajectory none of
    whose stamps is a frame's is an error naming the file."""
    from vispose.tagslam.tum import format_stamp, load_tum, sigma_path

    rules = stamp_rules(frames)
    read = BodyPoses({}, limits=limits)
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
        read.rule[body] = rule
        read.unmatched[body] = len(rows) - len(by_frame)
        sig = sigma_path(path)
        if sig.is_file():
            read.cov[body], cam = _sigma_covariances(sig, frames, stamps, by_frame)
            if cam is not None:
                read.cam_cov[body] = cam
            read.judged[body] = "world" if cam is None else "seen from the camera"
            if not read.cov[body] and not cam:  # a file without sigmas (vispose tagslam --no-covariances)
                read.judged[body] = "empty"
            elif limits is not None:
                read.dropped[body] = weak_poses(list(by_frame), read.cov[body] if cam is None else cam, limits)
                by_frame = {f: T for f, T in by_frame.items() if f not in read.dropped[body]}
        read.poses[body] = by_frame
        read.missing[body] = len(frames) - len(by_frame)
    return read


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
    ``body_T_obj``, each frame's clicks through that frame's body pose) with the covariance of
    the body seen from the camera where tag SLAM wrote it, else the camera's plus the body's
    world pose's (:func:`body_camera_covariances`). ``inputs``: the project's opened inputs."""
    poses = inputs.poses_by_name()
    if body is None:
        return poses, None
    ref = body_T_cam(project, poses, body)
    return ref, body_camera_covariances(project, inputs, body, ref)


def body_camera_covariances(
    project: Any, inputs: Any, body: str, body_T_cam: Mapping[str, F64], camera_cov: Mapping[str, F64] | None = None
) -> dict[str, F64]:
    """Per frame, the covariance of the camera pose ``body_T_cam`` (by image name) in the frame
    of moving body ``body`` (:func:`cameras_on_body`), what a fit of ``body_T_obj`` counts: the
    body seen from the camera where tag SLAM wrote it (the camera's own error cancels), else the
    camera's (``camera_cov``, default tag SLAM's from ``quality.csv``) plus the body's world
    pose's. ``inputs``: the project's opened inputs."""
    from vispose.project.uncertainty import camera_covariances

    read = load_body_poses(project.inputs.body_poses.path, inputs.sequence.frames, limits=None)
    if body in read.cam_cov:  # the body seen from the camera: the camera's own error cancels
        return cameras_on_body(body_T_cam, {}, read.cam_cov[body])
    cams = camera_covariances(inputs.quality) if camera_cov is None else camera_cov
    return cameras_on_body(body_T_cam, cams, read.cov.get(body, {}))


def on_body(unc: PoseUncertainty, world_T_body: F64, body_cov: F64 | None) -> PoseUncertainty:
    """The label uncertainty in one frame of an object mounted on a moving body: ``unc`` is of
    its ``body_T_obj`` (body frame), carried into the world by the frame's ``world_T_body``, plus
    the body pose's covariance ``body_cov`` (6, 6: rotation, position; a right perturbation in
    the body frame, tag SLAM's) to first order: moving the body by ``(w_b, v_b)`` turns the
    object by ``R w_b`` and moves its centre ``c`` (body frame) by ``R (w_b x c + v_b)``. The two
    are added as independent: in a frame the fit used (whose body error is in ``unc`` through
    :func:`cameras_on_body`) that errs on the large side. ``body_cov``
    may be of the world pose or of the pose seen from the camera (``cam_T_body``, the camera
    held): the same perturbation with the camera fixed (:func:`mounted_label`)."""
    T = np.asarray(world_T_body, dtype=np.float64)
    R = T[:3, :3]
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = R
    cov = A @ unc.cov @ A.T
    if body_cov is not None:
        A[3:, :3] = -R @ cross_matrix(unc.centre_world)
        cov = cov + A @ np.asarray(body_cov, dtype=np.float64) @ A.T
    centre = R @ unc.centre_world + T[:3, 3]
    return replace(unc, cov=cov, centre_world=centre, ray_world=R @ unc.ray_world)


def mounted_label(
    unc: PoseUncertainty, world_T_body: F64, cam_body_cov: F64 | None, world_body_cov: F64 | None
) -> tuple[PoseUncertainty | None, bool]:
    """A mounted object's label uncertainty in one frame (:func:`on_body`) and whether it is
    already of the pose seen from the camera. With the body's covariance seen from the camera
    (``cam_body_cov``, tag SLAM's ``cam_T_body``: what the label ``cam_T_obj = cam_T_body
    body_T_obj`` rests on, the camera's own error cancelling) it is that composed with the fit's
    (True: the caller adds no camera covariance). Else, with the world pose's (a sigma file
    without the camera-relative columns), that composed with the fit's (False: the caller adds
    the camera's covariance as independent, an upper bound: both come from the frame's tags).
    ``(None, False)`` where the body's pose has neither."""
    if cam_body_cov is not None:
        return replace(on_body(unc, world_T_body, cam_body_cov), camera_sigmas=True), True
    if world_body_cov is not None:
        return on_body(unc, world_T_body, world_body_cov), False
    return None, False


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
    "MAX_BODY_SIGMAS",
    "BodyPoses",
    "body_T_cam",
    "body_camera_covariances",
    "body_sigma_limits",
    "cameras_on_body",
    "click_poses",
    "mounted_label",
    "on_body",
    "stamp_rules",
    "limit_text",
    "load_body_poses",
    "sha256_trajectories",
    "trajectory_files",
    "weak_poses",
]
