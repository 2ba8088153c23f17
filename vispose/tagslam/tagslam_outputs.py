"""Files a bag solve writes (TagSLAM's, all atomically):

* ``trajectory_<body>.tum``: ``world_T_body`` of the moving body per stamp, in the ``map`` frame
  (the camera rig's, or the body static cameras watch: :mod:`vispose.tagslam.watched`);
* ``poses.yaml``: every static body (its pose and its tags' poses on it, TagSLAM tag frame; a
  watched moving body with its tags and no pose,
  marginal sigmas as noise; written as ``type: simple`` so it loads as a TagSLAM config again);
* ``camera_poses.yaml``: every camera's ``rig_T_cam`` with ``R`` (the input prior for constant
  extrinsics, the marginal's square-root information for estimated ones);
* ``tag_corners.txt``: ``time_stamp tagid cameraid corner u v`` (TagSLAM's columns, no header);
* ``error_map.txt``: ``optimizer_err time_stamp factor_name`` per tag observation
  (``proj:cam0-tag:5,t:607618``) and extrinsic prior (``app:cam:cam1,t:0``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vispose.io_utils import atomic_write, save_yaml
from vispose.tagslam.outputs import xyz_dict
from vispose.tagslam.rig_files import Extrinsic, save_camera_poses, sqrt_info_from_cov
from vispose.tagslam.tag_model import TAGSLAM_T_APRILTAG
from vispose.tagslam.tum import format_stamp, save_tum
from vispose.transforms import invert_T, matrix_to_rotvec
from vispose.typing import F64


def _short_time(stamp_ns: int) -> int:
    """TagSLAM's ``t:`` in factor names: the last three digits of the seconds and the milliseconds."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return (sec % 1000) * 1000 + nsec // 1_000_000


def _pose_block(T: F64, cov: F64 | None, default_sigma: float) -> dict[str, Any]:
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


def poses_document(run: Any) -> dict[str, Any]:
    """The ``poses.yaml`` mapping: static bodies with their tags (TagSLAM layout and tag frame)."""
    st, res, prob, cfg = run.result.state, run.result, run.problem, run.config
    sizes = {int(t): float(s) for o in prob.obs for t, s in zip(o.tag, o.size)}
    bodies = []
    for k, name in enumerate(run.static_bodies):
        spec = cfg.body(name)
        map_T_body = st.map_T_body.get(k, spec.pose.T if spec.pose is not None else np.eye(4))
        tags = []
        for t in sorted(st.map_T_tag):
            if cfg.body_of_tag(t) is not spec:
                continue
            body_T_tag = invert_T(map_T_body) @ st.map_T_tag[t] @ TAGSLAM_T_APRILTAG
            tags.append(
                {
                    "id": int(t),
                    "size": sizes.get(t, spec.default_tag_size),
                    "pose": _pose_block(body_T_tag, res.tag_cov.get(t), 1e-2),
                }
            )
        watched = run.watched is not None and run.watched.body == name  # moving: its tags only
        body: dict[str, Any] = {"is_static": not watched, "type": "simple"}
        if spec.default_tag_size is not None:
            body["default_tag_size"] = float(spec.default_tag_size)
        if not watched:
            body["pose"] = _pose_block(map_T_body, None, 1e-6)
        body["tags"] = tags
        bodies.append({name: body})
    return {"bodies": bodies}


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
    """Every output file of a :class:`~vispose.tagslam.rig_api.BagRunResult` into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    stamps = run.stamps_ns
    for body, traj in run.trajectories().items():
        save_tum(out / f"trajectory_{body}.tum", traj)
    save_yaml(out / "poses.yaml", poses_document(run))
    save_camera_poses(out / "camera_poses.yaml", _extrinsics_out(run))
    prob, res = run.problem, run.result
    with atomic_write(out / "tag_corners.txt") as f:
        for c, o in enumerate(prob.obs):
            for i in range(len(o)):
                stamp = format_stamp(int(stamps[int(o.frame[i])]))
                for k in range(4):
                    u, v = o.corners_uv[i, k]
                    f.write(f"{stamp} {int(o.tag[i])} {c} {k} {u:.3f} {v:.3f}\n")
    with atomic_write(out / "error_map.txt") as f:
        for kind, c, i, err in res.factor_errors:
            name = run.cameras[c].name
            if kind == "extrinsic":
                f.write(f"{err:.3f} 0.000000000 app:cam:{name},t:0\n")
                continue
            o = prob.obs[c]
            ns = int(stamps[int(o.frame[i])])
            f.write(f"{err:.3f} {format_stamp(ns)} proj:{name}-tag:{int(o.tag[i])},t:{_short_time(ns)}\n")


__all__ = ["poses_document", "write_bag_outputs"]
