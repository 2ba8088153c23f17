"""Every file tag SLAM writes (all atomically): the one writer of both front-ends.

An image folder (:func:`write_outputs`) to OUTDIR:

* ``camera_poses.csv``: ``image,x,y,z,qw,qx,qy,qz`` (``world_T_cam``, qw >= 0), read by ``vispose annotate``;
* ``quality.csv``: one row per frame (:data:`~vispose.tagslam.quality.QUALITY_HEADER`);
* ``poses.yaml``: TagSLAM's layout, one static body ``tag_map`` holding every mapped tag with
  ``pose`` {position, rotation (rotation vector), position_noise, rotation_noise} in TagSLAM's tag
  frame; loadable again as known tags (:func:`vispose.tagslam.config.load_tags_config`);
* ``tag_corners.txt``: ``time_stamp tagid cameraid corner u v`` (TagSLAM's columns; the time
  stamp is the frame index);
* ``error_map.txt``: ``optimizer_err time_stamp factor_name``, one line per tag observation
  (its four corner factors summed) and per tag prior;
* ``trajectory_<body>.tum``: ``world_T_body`` of each moving body of the tags file per frame it
  is posed in (every one, however weakly held: the annotation project drops the weak ones,
  ``vispose project new --max-body-sigma``), stamped by the frame's index in seconds
  (``12.000000000``: the rule :mod:`vispose.project.bodies` reads as "frame index").
* ``trajectory_<body>_sigma.csv``: ``stamp,position_sigma_m,rotation_sigma_deg`` of each of
  those poses, from its marginal covariance, and ``cam_position_sigma_m,cam_rotation_sigma_deg``
  of the body seen from the frame's camera (``GraphResult.cam_body_cov``: what a label on the
  body rests on) (:func:`vispose.tagslam.tum.save_sigmas`; the annotator's label uncertainty
  of objects mounted on the body).

TagSLAM's inputs and a bag (:func:`write_bag_outputs`), TagSLAM's files:

* ``trajectory_<body>.tum``: ``world_T_body`` of each moving body per stamp it is posed at, in the
  ``map`` frame (the camera rig unless static, and every other moving body);
* ``trajectory_<body>_sigma.csv``: the sigmas of each pose of a moving body besides the rig
  (its exact marginal), and of the body seen from the rig at that stamp (``rig_T_body``: the
  solver's ``body_T_rig`` key, ``RigResult.moving_rig_cov``; empty where the body was carried
  without being seen); the rig's own per-stamp sigmas are not written;
* ``poses.yaml``: as TagSLAM's ``writePoses``: every body of the config in its order, keys
  ``type``, ``is_static``, ``default_tag_size`` (0 for none), a static body's ``pose`` (static
  cameras' body too; its prior's sigmas as noise), the posed tags on it in its frame (TagSLAM tag
  frame, marginal sigmas as noise); a moving body (the rig with the tags it carries, every other
  moving body with its tags) has no pose; written as ``type: simple`` so it loads as a TagSLAM
  config again (:func:`poses_document`);
* ``camera_poses.yaml``: every camera's ``rig_T_cam`` with ``R`` (the input prior for constant
  extrinsics, the marginal's square-root information for estimated ones);
* ``calibration.yaml``: TagSLAM's ``writeFullCalibration``, per camera ``T_cam_body`` (``cam_T_rig``)
  and its intrinsics in Kalibr's layout (:func:`calibration_document`);
* ``tag_diagnostics.txt``: TagSLAM's ``writeTagDiagnostics``, per posed tag with a pose prior
  ``id |d| dx dy dz   ang: deg wx wy wz`` of ``prior^-1 solved`` (:func:`tag_diagnostics_text`);
* ``tag_corners.txt``: ``time_stamp tagid cameraid corner u v`` (TagSLAM's columns, no header);
* ``error_map.txt``: ``optimizer_err time_stamp factor_name`` per tag observation
  (``proj:cam0-tag:5,t:607618``) and extrinsic prior (``app:cam:cam1,t:0``);
* ``time_diagnostics.txt``: TagSLAM's ``writeTimeDiagnostics``, per stamp ``time_stamp total``
  then ``factor_name:err=E`` of each of its factors in ``error_map.txt``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from vispose.camera import CameraModel
from vispose.camera.files.kalibr import kalibr_entry
from vispose.io_utils import atomic_write, save_yaml
from vispose.poses import save_pose_csv
from vispose.tagslam.quality import QUALITY_HEADER, FrameQuality
from vispose.tagslam.rig_files import Extrinsic, save_camera_poses, sqrt_info_from_cov
from vispose.tagslam.tag_model import TAGSLAM_T_APRILTAG
from vispose.tagslam.tum import format_stamp, save_sigmas, save_tum, sigma_path
from vispose.transforms import invert_T, matrix_to_rotvec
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


def pose_block(T: F64, cov: F64 | None, default_sigma: float) -> dict[str, Any]:
    """A TagSLAM ``pose`` block: position, rotation vector and the sigmas of ``cov`` (6x6, rotation
    first), ``default_sigma`` where it has none."""
    if cov is not None and np.all(np.isfinite(np.diag(cov))):
        sd = np.sqrt(np.maximum(np.diag(cov), 1e-18))
        rn, pn = sd[:3], sd[3:]
    else:
        rn = pn = np.full(3, default_sigma)
    return {
        "position": xyz_dict(T[:3, 3]),
        "rotation": xyz_dict(matrix_to_rotvec(T[:3, :3])),
        "position_noise": xyz_dict(pn),
        "rotation_noise": xyz_dict(rn),
    }


def _tag_entry(t: int, size: float | None, tagslam_T_tag: F64, cov: F64 | None) -> dict[str, Any]:
    """One tag of a ``poses.yaml`` body: id, size and its pose (TagSLAM tag frame, 1 cm / 0.01 rad
    where ``cov`` has no sigmas)."""
    return {"id": int(t), "size": size, "pose": pose_block(tagslam_T_tag, cov, 1e-2)}


def _body_head(is_static: bool, default_tag_size: float | None) -> dict[str, Any]:
    """The first keys of a ``poses.yaml`` body in TagSLAM's order (``Body::writeCommon``): ``type:
    simple``, ``is_static``, ``default_tag_size`` (0 for none, as TagSLAM writes it)."""
    size = 0 if default_tag_size is None else float(default_tag_size)
    return {"type": "simple", "is_static": is_static, "default_tag_size": size}


def tag_map_document(
    world_T_tag: dict[int, F64], sizes: dict[int, float], tag_cov: dict[int, F64], default_size: float | None = None
) -> dict[str, Any]:
    """The ``poses.yaml`` mapping (TagSLAM ``bodies:`` layout, TagSLAM tag frame)."""
    tags = []
    for t in sorted(world_T_tag):
        T = world_T_tag[t] @ TAGSLAM_T_APRILTAG  # our tag frame -> TagSLAM's
        tags.append(_tag_entry(t, float(sizes[t]), T, tag_cov.get(t)))
    body = _body_head(True, default_size)  # TagSLAM's order: type, is_static, default_tag_size, pose, tags
    body.update({"pose": pose_block(np.eye(4), None, 1e-6), "tags": tags})
    return {"bodies": [{"tag_map": body}]}


def write_outputs(out: Path, result: Any, camera: CameraModel) -> None:
    """Write every output file of a :class:`~vispose.tagslam.api.TagSlamResult` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    save_pose_csv(out / "camera_poses.csv", result.world_T_cam)
    for body, traj in result.graph.world_T_body.items():
        save_tum(out / f"trajectory_{body}.tum", {int(f) * 1_000_000_000: T for f, T in traj.items()})
        cov = result.graph.body_cov.get(body, {})
        cam_cov = result.graph.cam_body_cov.get(body, {})
        save_sigmas(
            sigma_path(out / f"trajectory_{body}.tum"),
            {int(f) * 1_000_000_000: C for f, C in cov.items()},
            {int(f) * 1_000_000_000: C for f, C in cam_cov.items()},
        )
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


def _short_time(stamp_ns: int) -> int:
    """TagSLAM's ``t:`` in factor names: the last three digits of the seconds and the milliseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return (sec % 1000) * 1000 + nsec // 1_000_000


def _static_body_pose(run: Any, k: int, spec: Any, has_tags: bool) -> F64 | None:
    """``map_T_body`` of static body ``k`` as the solve left it: solved, else its prior, else the
    map frame's identity where its tags are posed (such a body's tags are free in the map, so the
    map frame is its frame), else None (nothing of it posed: no pose written, as TagSLAM)."""
    st = run.result.state
    if k in st.map_T_body:
        return np.asarray(st.map_T_body[k])
    if spec.pose is not None:
        return np.asarray(spec.pose.T)
    return np.eye(4) if has_tags else None


def _pose_noise_cov(spec: Any) -> F64 | None:
    """The 6x6 (rotation first) of a body's pose prior, for its written noise (None: no prior)."""
    if spec.pose is None:
        return None
    return np.diag(np.concatenate([spec.pose.rotation_noise, spec.pose.position_noise]) ** 2)


def _body_tags(run: Any, name: str, spec: Any, sizes: dict[int, float]) -> list[tuple[int, F64]]:
    """``(tag, body_T_tag)`` (our tag frame) of every posed tag on body ``name``, by id."""
    st, prob = run.result.state, run.problem
    if not spec.is_static:
        if name == run.rig_body:  # tags carried by the moving rig (RigProblem.rig_tag), rig frame
            return [(t, st.body_T_tag[t]) for t in sorted(prob.rig_tag) if t in st.body_T_tag]
        k = prob.moving.index(name)
        return [(t, T) for t, T in sorted(st.body_T_tag.items()) if prob.moving_of(t) == k]
    return [(t, st.map_T_tag[t]) for t in sorted(st.map_T_tag) if run.config.body_of_tag(t) is spec]


def poses_document(run: Any) -> dict[str, Any]:
    """The ``poses.yaml`` mapping as TagSLAM's ``writePoses`` writes it: every body of the config in
    its order with ``type``, ``is_static``, ``default_tag_size``, a static body's ``pose`` and the
    posed tags on it (``body_T_tag``, TagSLAM tag frame, marginal sigmas as noise); a moving body
    (the rig too) has no pose. Boards are written as ``type: simple`` listing their tags (TagSLAM
    writes the layout alone, losing the tags' estimated places)."""
    res, prob, cfg = run.result, run.problem, run.config
    sizes = {int(t): float(s) for o in prob.obs for t, s in zip(o.tag, o.size)}
    bodies = []
    for spec in cfg.bodies:
        tags = _body_tags(run, spec.name, spec, sizes)
        body = _body_head(spec.is_static, spec.default_tag_size)
        body_T_map = np.eye(4)
        if spec.is_static:
            map_T_body = _static_body_pose(run, run.static_bodies.index(spec.name), spec, bool(tags))
            if map_T_body is not None:
                body["pose"] = pose_block(map_T_body, _pose_noise_cov(spec), 1e-6)
                body_T_map = invert_T(map_T_body)
        body["tags"] = [
            _tag_entry(
                t,
                sizes.get(t, spec.tags[t].size if t in spec.tags else spec.default_tag_size),
                body_T_map @ T @ TAGSLAM_T_APRILTAG,
                res.tag_cov.get(t),
            )
            for t, T in tags
        ]
        bodies.append({spec.name: body})
    return {"bodies": bodies}


def calibration_document(run: Any) -> dict[str, Any]:
    """TagSLAM's ``calibration.yaml`` (``writeFullCalibration``): per camera with a pose its
    ``T_cam_body`` (``cam_T_rig``, 4 rows of 4) and its intrinsics in Kalibr's layout."""
    st = run.result.state
    doc: dict[str, Any] = {}
    for c, rc in enumerate(run.cameras):
        if c not in st.rig_T_cam:
            continue
        cam_T_rig = invert_T(st.rig_T_cam[c])
        rows = [[0.0 if abs(float(v)) < 1e-15 else float(f"{float(v):.9g}") for v in r] for r in cam_T_rig]
        doc[rc.name] = {"T_cam_body": rows, **kalibr_entry(rc.camera)}
    return doc


def tag_diagnostics_text(run: Any) -> str:
    """TagSLAM's ``tag_diagnostics.txt`` (``writeTagDiagnostics``): per posed tag with a pose prior
    on its body, ``id |d| dx dy dz   ang: deg wx wy wz`` of ``prior^-1 solved`` (TagSLAM tag
    frame, m and rad; the angle in degrees)."""
    lines = []
    for spec in run.config.bodies:
        posed = dict(_body_tags(run, spec.name, spec, {}))
        body_T_map = np.eye(4)
        if spec.is_static:
            map_T_body = _static_body_pose(run, run.static_bodies.index(spec.name), spec, bool(posed))
            body_T_map = invert_T(map_T_body) if map_T_body is not None else body_T_map
        for t, tspec in spec.tags.items():
            if tspec.body_T_tag is None or t not in posed:
                continue
            diff = invert_T(tspec.body_T_tag.T) @ body_T_map @ posed[t]  # the flip cancels: same frame both sides
            d, w = diff[:3, 3], matrix_to_rotvec(diff[:3, :3])
            vec = "".join(f" {v:7.3f}" for v in d)
            ang = "".join(f" {v:7.3f}" for v in w)
            lines.append(f"{t:3d} {np.linalg.norm(d):6.3f}{vec}   ang: {np.degrees(np.linalg.norm(w)):.3f}{ang}\n")
    return "".join(lines)


def _extrinsics_out(run: Any) -> dict[str, Extrinsic]:
    st, res = run.result.state, run.result
    out = {}
    for c, rc in enumerate(run.cameras):
        if c not in st.rig_T_cam:
            continue
        given = run.extrinsics_in.get(rc.name)
        cov = res.extrinsic_cov.get(c)
        if cov is not None:
            R = sqrt_info_from_cov(cov)
        else:
            R = given.sqrt_info if given is not None else np.eye(6) * 1e6
        out[rc.name] = Extrinsic(st.rig_T_cam[c], R)
    return out


def write_bag_outputs(out: Path, run: Any) -> None:
    """Every output file of a :class:`~vispose.tagslam.rig_api.BagRunResult` into ``out`` (the bag
    front-end's files, see the module docstring)."""
    out.mkdir(parents=True, exist_ok=True)
    stamps = run.stamps_ns
    for body, traj in run.trajectories().items():
        save_tum(out / f"trajectory_{body}.tum", traj)
    for k, body in enumerate(run.problem.moving):
        cov = {int(stamps[s]): C for (b, s), C in run.result.moving_cov.items() if b == k}
        seen = {int(stamps[s]): C for (b, s), C in run.result.moving_rig_cov.items() if b == k}
        save_sigmas(sigma_path(out / f"trajectory_{body}.tum"), cov, seen)
    save_yaml(out / "poses.yaml", poses_document(run))
    save_camera_poses(out / "camera_poses.yaml", _extrinsics_out(run))
    save_yaml(out / "calibration.yaml", calibration_document(run), flow=None)
    with atomic_write(out / "tag_diagnostics.txt") as f:
        f.write(tag_diagnostics_text(run))
    prob = run.problem
    with atomic_write(out / "tag_corners.txt") as f:
        for c, o in enumerate(prob.obs):
            for i in range(len(o)):
                stamp = format_stamp(int(stamps[int(o.frame[i])]))
                for k in range(4):
                    u, v = o.corners_uv[i, k]
                    f.write(f"{stamp} {int(o.tag[i])} {c} {k} {u:.3f} {v:.3f}\n")
    factors = _named_factors(run)
    with atomic_write(out / "error_map.txt") as f:
        f.writelines(f"{err:.3f} {format_stamp(ns)} {name}\n" for err, ns, name in factors)
    by_stamp: dict[int, list[tuple[float, str]]] = {}
    for err, ns, name in factors:
        by_stamp.setdefault(ns, []).append((err, name))
    with atomic_write(out / "time_diagnostics.txt") as f:  # TagSLAM's writeTimeDiagnostics
        for ns, errs in sorted(by_stamp.items()):
            each = "".join(f" {name}:err={err:g}" for err, name in errs)
            f.write(f"{format_stamp(ns)} {sum(e for e, _ in errs):g}{each}\n")


def _named_factors(run: Any) -> list[tuple[float, int, str]]:
    """``(error, stamp ns, TagSLAM's factor name)`` of every factor of ``RigResult.factor_errors``:
    ``proj:cam0-tag:5,t:607618`` per observation, ``app:cam:cam1,t:0`` per extrinsic prior (stamp 0)."""
    out = []
    for kind, c, i, err in run.result.factor_errors:
        name = run.cameras[c].name
        if kind == "extrinsic":
            out.append((float(err), 0, f"app:cam:{name},t:0"))
            continue
        o = run.problem.obs[c]
        ns = int(run.stamps_ns[int(o.frame[i])])
        out.append((float(err), ns, f"proj:{name}-tag:{int(o.tag[i])},t:{_short_time(ns)}"))
    return out


__all__ = [
    "calibration_document",
    "pose_block",
    "poses_document",
    "tag_diagnostics_text",
    "tag_map_document",
    "write_bag_outputs",
    "write_outputs",
    "write_quality_csv",
    "xyz_dict",
]
