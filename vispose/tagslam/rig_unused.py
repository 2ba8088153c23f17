"""Why observations of a rig solve were not used, counted per camera and reason (the summary's
``observations not used`` line), and the error for a camera left with none of its observations."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence

import numpy as np

from vispose.errors import VisposeError
from vispose.tagslam.rig_graph import RigProblem, RigResult

NO_EXTRINSIC = (
    "its camera's extrinsic could not be initialised (no prior in camera_poses.yaml and no stamp"
    " shared with a posed camera whose extrinsic is known; unsynchronized cameras need"
    " use_approximate_sync: true)"
)
NO_STAMP = "at a stamp without a pose"
NO_TAG = "of a tag not connected to the map"
NO_BODY_POSE = "of a moving body's tag at a stamp where that body has no pose"
REJECTED = "rejected above --drop-rms"
NO_PROJECTION = "not projecting into the camera at the solved poses"


def unused_reasons(prob: RigProblem, res: RigResult) -> list[Counter[str]]:
    """Per camera: each reason (the constants above) an observation is not used, with its count."""
    st = res.state
    out = []
    for c, o in enumerate(prob.obs):
        why: Counter[str] = Counter()
        for i in np.flatnonzero(~res.used[c]):
            if c not in st.rig_T_cam:
                why[NO_EXTRINSIC] += 1
            elif int(o.frame[i]) not in st.map_T_rig:
                why[NO_STAMP] += 1
            elif st.tag_at(prob, int(o.tag[i]), int(o.frame[i])) is None:
                why[NO_TAG if prob.moving_of(int(o.tag[i])) is None else NO_BODY_POSE] += 1
            elif np.all(np.isfinite(res.residuals_px[c][i])):
                why[REJECTED] += 1
            else:
                why[NO_PROJECTION] += 1
        out.append(why)
    return out


def unused_line(names: Sequence[str], reasons: Sequence[Counter[str]]) -> str:
    """``cam2: 275 its camera's extrinsic ...; cam0: 3 at a stamp without a pose`` ('' if none)."""
    parts = []
    for name, why in zip(names, reasons):
        if why:
            parts.append(f"{name}: " + ", ".join(f"{n} {w}" for w, n in why.most_common()))
    return "; ".join(parts)


def check_every_camera_used(names: Sequence[str], prob: RigProblem, reasons: Sequence[Counter[str]]) -> None:
    """A camera with observations of which none is used is an error naming why (its figures would
    be empty: no corner RMS, no extrinsic)."""
    for name, o, why in zip(names, prob.obs, reasons):
        if len(o) and sum(why.values()) == len(o):
            raise VisposeError(
                f"none of camera {name}'s {len(o)} tag observations is used: "
                + ", ".join(f"{n} {w}" for w, n in why.most_common()),
                hint="give it an extrinsic prior in camera_poses.yaml, or solve without it (--camera-name)"
                if NO_EXTRINSIC in why
                else "solve without it (--camera-name), or give its tags poses that connect them to the map",
            )


__all__ = ["check_every_camera_used", "unused_line", "unused_reasons"]
