"""TagSLAM's ``use_approximate_sync``: detections of cameras that are not triggered together,
matched to the first camera's messages before the solve.

TagSLAM runs ROS's ApproximateTime filter over the tag topics and poses the rig once per matched
set, at the set's stamp. Here the sets are led by the first camera of cameras.yaml: every
message of another camera (empty ones included) goes to the first camera's message nearest in
time, if within half that camera's median message interval; of several messages of one camera
nearest to the same lead message, the nearest is kept. Matched detections take the lead stamp;
the others are dropped and counted (``BagDetections.dropped``), and the rig is posed at the lead
camera's stamps only.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from vispose.tagslam.bag import BagDetections
from vispose.typing import I64


def half_median_interval(stamps_ns: I64) -> float:
    """The matching tolerance of approximate sync: half the median interval of ``stamps_ns``
    (sorted; 0 with fewer than two)."""
    return float(np.median(np.diff(stamps_ns))) / 2 if len(stamps_ns) >= 2 else 0.0


def match_nearest(lead: I64, msgs: I64, tol: float) -> dict[int, int]:
    """``{message stamp: lead stamp}`` for the messages matched (nearest lead, one per lead)."""
    if lead.size == 0 or msgs.size == 0:
        return {}
    j = np.clip(np.searchsorted(lead, msgs), 1, max(len(lead) - 1, 1))
    lo = np.clip(j - 1, 0, len(lead) - 1)
    hi = np.clip(j, 0, len(lead) - 1)
    near = np.where(np.abs(msgs - lead[lo]) <= np.abs(msgs - lead[hi]), lo, hi)
    dt = np.abs(msgs - lead[near]).astype(np.float64)
    out: dict[int, int] = {}
    taken: set[int] = set()
    for k in np.lexsort((dt, near)):  # per lead message, nearest first
        if dt[k] <= tol and int(near[k]) not in taken:
            taken.add(int(near[k]))
            out[int(msgs[k])] = int(lead[near[k]])
    return out


def approximate_sync(det: BagDetections) -> BagDetections:
    """``det`` with every camera's detections moved to the lead (first) camera's stamps (module
    docstring); unmatched ones dropped and counted with the reason."""
    if len(det.cameras) < 2 or not det.camera_frames:
        return det
    lead = det.camera_frames[0]
    tol = half_median_interval(lead)
    stamp = det.stamp_ns.copy()
    keep = np.ones(len(det), dtype=bool)
    frames = [lead]
    for c in range(1, len(det.cameras)):
        match = match_nearest(lead, det.camera_frames[c], tol)
        frames.append(np.asarray(sorted(set(match.values())), dtype=np.int64))
        for i in np.flatnonzero(det.camera == c):
            new = match.get(int(stamp[i]))
            if new is None:
                keep[i] = False
            else:
                stamp[i] = new
    why = (
        f"not matched by use_approximate_sync (no {det.cameras[0]} message within {tol / 1e6:.1f} ms,"
        " or another message of the camera nearer to it)"
    )
    n = int(np.sum(~keep))
    return replace(
        det,
        stamp_ns=stamp[keep],
        camera=det.camera[keep],
        tag=det.tag[keep],
        hamming=det.hamming[keep],
        corners_uv=det.corners_uv[keep],
        frames_ns=lead.copy(),
        dropped=det.dropped + (((why, n),) if n else ()),
        camera_frames=tuple(frames),
    )


__all__ = ["approximate_sync", "half_median_interval", "match_nearest"]
