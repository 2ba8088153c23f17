"""``run_tagslam_bag``: TagSLAM's own inputs (tagslam.yaml, cameras.yaml, camera_poses.yaml and a
bag of detections) solved in one batch; the outputs TagSLAM writes plus a TUM trajectory.
"""

from __future__ import annotations

import functools
import math
import time
from collections import Counter
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vispose.errors import VisposeError
from vispose.tagslam.amnesia import MotionPrior, motion_of, solve_tagslam
from vispose.tagslam.bag import load_bag_detections
from vispose.tagslam.bag_open import DEFAULT_MAX_BYTES
from vispose.tagslam.bodies import DropReport, build_rig_problem, known_world_tags, rig_body_of, static_default_dropped
from vispose.tagslam.flip_risk import apply_tagslam_filters, init_view
from vispose.tagslam.frame_filters import FrameDrops, drop_lines, unseen_bodies
from vispose.tagslam.init import InitOptions
from vispose.tagslam.odometry import moving_odometry, odometry_links, odometry_topics
from vispose.tagslam.outputs import write_bag_outputs
from vispose.tagslam.problem import RigOptions, RigProblem, RigResult, RigState
from vispose.tagslam.rig_files import Extrinsic, RigCamera, load_camera_poses, load_rig_cameras
from vispose.tagslam.rig_init import initial_state
from vispose.tagslam.rig_unused import check_every_camera_used, unused_line, unused_reasons
from vispose.tagslam.sync import approximate_sync
from vispose.tagslam.tagslam_config import PosePrior, TagslamConfig, load_tagslam_config
from vispose.transforms import rotation_angle
from vispose.typing import F64, I64


@dataclass(frozen=True)
class BagOptions:
    pixel_noise: float | None = None  # None: tagslam.yaml's pixel_noise
    robust: bool = False  # Huber loss and rejection of observations above drop_rms_px
    drop_rms_px: float = 3.0
    covariances: bool = True
    cameras: tuple[str, ...] = ()  # solve with these cameras only (default: all)
    max_bag_bytes: int = DEFAULT_MAX_BYTES  # cap on a .bag.bz2's decompressed size
    init: InitOptions = field(default_factory=InitOptions)


#: a camera's corner RMS above both of these (times the pixel noise, px) is warned about
POOR_FIT_RATIO = 10.0
POOR_FIT_PX = 5.0


def _rms(r: np.ndarray) -> float:
    return float(np.sqrt(np.mean(r**2))) if r.size else math.nan


@dataclass
class BagRunResult:
    config: TagslamConfig
    cameras: list[RigCamera]
    extrinsics_in: dict[str, Extrinsic]
    rig_body: str
    static_bodies: list[str]
    stamps_ns: I64
    problem: RigProblem
    result: RigResult
    drops: DropReport
    timings: dict[str, float]
    anchor: int | None = None  # the tag that fixes a map frame the config leaves free
    bag_line: str = ""  # what the bag held and what its reader dropped (BagDetections.line)
    odometry_line: str = ""  # the moving body's odometry (OdometryLinks.line), where the config has one
    notes: list[str] = field(default_factory=list)  # hook: more summary lines (amnesia, fake odometry)
    thrown: list[int] = field(default_factory=list)  # stamps thrown away above max_subgraph_error (frame_filters)

    def trajectories(self) -> dict[str, dict[int, F64]]:
        """``{body: {stamp_ns: map_T_body}}`` of every moving body: the rig (unless static) and the others."""
        by_stamp = {int(self.stamps_ns[s]): T for s, T in self.map_T_rig.items()}
        out = {} if self.problem.static_rig else {self.rig_body: by_stamp}
        for k, name in enumerate(self.problem.moving):
            out[name] = {int(self.stamps_ns[s]): T for s, T in self.result.state.moving_poses(k).items()}
        return out

    def moving_lines(self) -> list[str]:
        """Per moving body besides the rig: the stamps posed, and those not posed with the reason."""
        st, out = self.result.state, []
        for k, name in enumerate(self.problem.moving):
            tags = set(self.problem.moving_tags(k))
            seen = {int(f) for o in self.problem.obs for f, t in zip(o.frame, o.tag) if int(t) in tags}
            posed = set(st.moving_poses(k))
            thrown = set(self.thrown) - posed - seen
            no_rig = {s for s in seen - posed if s not in st.map_T_rig}
            parts = [f"posed at {len(posed)} of {len(self.stamps_ns)} stamps"]
            if posed - seen:  # hook (issue #26): carried there by its odometry or fake odometry
                parts[0] += f" ({len(posed - seen)} through its odometry or fake odometry alone, none of its tags seen)"
            for n, why in (
                (len(self.stamps_ns) - len(seen | posed | thrown), "none of its tags seen"),
                (len(thrown), "the stamp thrown away above max_subgraph_error"),
                (len(no_rig), "its tags seen but the rig not posed"),
                (len(seen - posed - no_rig), "its tags seen, not placed (no tag with a known pose on it seen)"),
            ):
                if n:
                    parts.append(f"{n} not posed: {why}")
            out.append(f"moving body {name}: " + ", ".join(parts))
        return out

    @property
    def map_T_rig(self) -> dict[int, F64]:
        return self.result.state.map_T_rig

    def corner_rms(self) -> float:
        return _rms(np.concatenate([res[u].ravel() for res, u in zip(self.result.residuals_px, self.result.used)]))

    @functools.cached_property
    def unused(self) -> list[Counter[str]]:
        """Per camera: why its unused observations were not used (:mod:`vispose.tagslam.rig_unused`;
        computed once, for the check and the summary)."""
        return unused_reasons(self.problem, self.result)

    def single_view_stamps(self) -> int:
        """Posed stamps whose pose rests on one used tag observation (all cameras together)."""
        frames = [o.frame[u] for o, u in zip(self.problem.obs, self.result.used)]
        if not frames:
            return 0
        ids, counts = np.unique(np.concatenate(frames), return_counts=True)
        return sum(1 for f, n in zip(ids.tolist(), counts.tolist()) if n == 1 and f in self.result.state.map_T_rig)

    def camera_rms(self) -> dict[str, float]:
        """Corner RMS (px) of the used observations per camera."""
        return {cam.name: _rms(res[u]) for cam, res, u in zip(self.cameras, self.result.residuals_px, self.result.used)}

    def poor_fit_lines(self) -> list[str]:
        """A warning per camera whose corners the solve fits far worse than the pixel noise
        (RMS above ``POOR_FIT_RATIO`` times it and ``POOR_FIT_PX``): a wrong extrinsic or map
        the solve could not leave, its poses not to be trusted (the RMS alone would not say so)."""
        noise = self.config.pixel_noise
        bad = {
            n: v
            for n, v in self.camera_rms().items()
            if math.isfinite(v) and v > max(POOR_FIT_PX, POOR_FIT_RATIO * noise)
        }
        return [
            f"warning: camera {n}'s corner RMS {v:.1f} px is over {POOR_FIT_RATIO:g}x the pixel noise"
            f" ({noise:g} px): the solve did not fit it (a wrong extrinsic, tag map or local minimum);"
            " its extrinsic and the stamps it poses are not to be trusted (check its camera_poses.yaml"
            " entry and the filters that left it few observations)"
            for n, v in bad.items()
        ]

    def _bodies_line(self) -> str:
        others = "".join(f", {m} (moving)" for m in self.problem.moving)
        if self.problem.static_rig:
            static = [
                f"{b} ({len(self.cameras)} static camera(s))" if b == self.rig_body else b for b in self.static_bodies
            ]
            return f"bodies: {others[2:] or '-'}, static: {', '.join(static)}"
        return (
            f"bodies: {self.rig_body} (moving, {len(self.cameras)} camera(s)){others},"
            f" static: {', '.join(self.static_bodies)}"
        )

    def _static_rig_line(self) -> str:
        """How static cameras were solved: one pose of their body, and from what."""
        if self.config.body(self.rig_body).pose is not None:
            where = "its pose prior"
        elif self.problem.static_rig_prior is not None:
            where = "the identity: no pose prior and no static tag of known pose seen, the map is its frame"
        else:
            where = "no pose prior: placed by the static tags of known pose"
        movers = ", ".join(self.problem.moving) or "-"
        poses = list(self.map_T_rig.values())
        pos = max((float(np.linalg.norm(T[:3, 3] - poses[0][:3, 3])) for T in poses), default=0.0)
        ang = max((float(rotation_angle(T[:3, :3], poses[0][:3, :3])) for T in poses), default=0.0)
        if self.config.amnesia and self.config.body(self.rig_body).pose is None:
            where += "; amnesia: carried from each stamp to the next at TagSLAM's 1 mm / 1 mrad bolt"
        return (
            f"static cameras: {len(self.cameras)} on {self.rig_body}, one pose for every stamp ({where};"
            f" its {len(poses)} stamps' poses within {1e3 * pos:.3f} mm / {np.degrees(ang):.3f} deg of one"
            f" another); moving bodies posed per stamp they are seen: {movers}"
        )

    def summary(self) -> str:
        res, st = self.result, self.result.state
        n_stamps = len(self.stamps_ns)
        seen = {int(f) for o in self.problem.obs for f in o.frame}
        est = [self.cameras[c].name for c in self.problem.free if c in st.rig_T_cam]
        lines = [
            self._bodies_line(),
            f"stamps: {n_stamps}, with tags {len(seen)}, posed {len(st.map_T_rig)}",
            f"tags mapped: {len(st.map_T_tag)}"
            + (f" (+{len(st.body_T_tag)} on moving bodies)" if st.body_T_tag else "")
            + f", observations used {sum(int(u.sum()) for u in res.used)}"
            f" of {sum(len(o) for o in self.problem.obs)}",
            f"corner RMS: {self.corner_rms():.3f} px"
            + (
                " ("
                + ", ".join(f"{n} {v:.3f}" if math.isfinite(v) else f"{n} -" for n, v in self.camera_rms().items())
                + ")"
                if len(self.cameras) > 1
                else ""
            )
            + f"; extrinsics estimated: {', '.join(est) or '-'}",
            "time: " + ", ".join(f"{k} {v:.1f} s" for k, v in self.timings.items()),
        ]
        lines += self.poor_fit_lines()
        if self.bag_line:
            lines.insert(1, self.bag_line)
        if self.problem.static_rig:
            lines.insert(1, self._static_rig_line())
        if self.anchor is not None:
            lines.append(
                f"map frame: free in the config (no seen tag has a known pose): tag {self.anchor} at the origin"
            )
        dropped = self.drops.line()
        if dropped:
            lines.append("detections dropped: " + dropped)
        not_used = unused_line([c.name for c in self.cameras], self.unused)
        if not_used:
            lines.append("observations not used: " + not_used)
        single = self.single_view_stamps()
        if single:
            lines.append(
                f"stamps posed from one tag observation: {single} (one view of one tag: nothing checks its pose"
                " against IPPE's other solution)"
            )
        if self.odometry_line:
            lines.append(self.odometry_line)
            by_odom = len(set(st.map_T_rig) - seen)
            if by_odom:
                lines.append(f"stamps posed through odometry alone (no tag in any camera): {by_odom}")
        no_tag = n_stamps - len(seen | set(st.map_T_rig) | set(self.thrown))  # thrown: said on their drop line
        if no_tag:
            lines.append(f"stamps not posed, no tag in any camera: {no_tag}")
        unposed = sorted(seen - set(st.map_T_rig))
        if unposed:
            lines.append(f"stamps with tags but no pose: {len(unposed)}")
        unmapped = sorted({int(t) for o in self.problem.obs for t in o.tag} - set(st.map_T_tag) - set(st.body_T_tag))
        if unmapped:
            lines.append("tags not connected to the map: " + ", ".join(map(str, unmapped[:20])))
        lines += self.moving_lines()
        lines += self.notes
        if self.config.ignored:
            lines.append("ignored settings: " + ", ".join(self.config.ignored))
        if res.damped:
            lines.append(
                "held only by a loose prior (too ill-conditioned for Cholesky; damped, step corrected exactly): "
                + ", ".join(res.damped)
            )
        if res.unconstrained:
            lines.append("unconstrained (removed): " + ", ".join(res.unconstrained[:10]))
        if res.covariance_skipped:
            lines.append("covariances skipped: " + ", ".join(res.covariance_skipped[:10]))
        return "\n".join(lines)


def _free_world_anchor(prob: RigProblem, known: dict[int, F64]) -> int | None:
    """Where no seen tag has a map pose from the config, the most-seen tag is put at the origin
    (a tight prior; TagSLAM would stop): returns it, or None when the config fixes the map. Only a
    static tag can hold the map (not one on a moving body or on the rig itself)."""
    seen = np.concatenate([o.tag for o in prob.obs])
    if np.isin(seen, list(known)).any() or seen.size == 0:
        return None
    seen = seen[~np.isin(seen, [*prob.moving_tag, *prob.rig_tag])]
    if seen.size == 0:
        return None
    ids, counts = np.unique(seen, return_counts=True)
    tag = int(ids[np.argmax(counts)])
    prob.tag_prior[tag] = PosePrior(np.eye(4), np.full(3, 1e-6), np.full(3, 1e-6))
    return tag


def _selected_cameras(cameras_file: str | Path, names: tuple[str, ...]) -> list[RigCamera]:
    """The cameras of ``cameras.yaml``, only those ``names`` where given (an unknown one is an error)."""
    cams = load_rig_cameras(cameras_file)
    if not names:
        return cams
    unknown = [c for c in names if c not in {rc.name for rc in cams}]
    if unknown:
        raise VisposeError(
            f"no camera {unknown[0]!r}", path=cameras_file, hint="cameras: " + ", ".join(c.name for c in cams)
        )
    return [c for c in cams if c.name in names]


def _initial(prob: RigProblem, opt: BagOptions, tagslam_config: str | Path) -> tuple[RigState, int | None]:
    """The initial state from the tags of known map pose (or the anchor put at the origin where the
    config fixes no map frame: returned too); no posed stamp is an error naming the tags."""
    known = known_world_tags(prob)
    # static cameras with a pose prior (or at the identity) fix the map frame themselves
    anchor = None if prob.static_rig_prior is not None else _free_world_anchor(prob, known)
    if anchor is not None:
        known = {anchor: prob.tag_prior[anchor].T}
    init = initial_state(prob, known, opt.init)
    if not init.map_T_rig:
        seen = sorted({int(t) for o in prob.obs for t in o.tag})
        raise VisposeError(
            "no stamp sees a tag whose map pose is known",
            path=tagslam_config,
            hint="tags with a pose: "
            + ", ".join(map(str, sorted(known)))
            + "; seen: "
            + ", ".join(map(str, seen[:20])),
        )
    return init, anchor


def run_tagslam_bag(
    tagslam_config: str | Path,
    cameras_file: str | Path,
    camera_poses: str | Path | None,
    bag: str | Path,
    out_dir: str | Path | None,
    options: BagOptions | None = None,
) -> BagRunResult:
    """Solve a TagSLAM problem in one batch; with ``out_dir`` write the outputs there
    (:mod:`vispose.tagslam.outputs`)."""
    opt = options or BagOptions()
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    cfg = load_tagslam_config(tagslam_config)
    cams = _selected_cameras(cameras_file, opt.cameras)
    extrinsics = load_camera_poses(camera_poses) if camera_poses is not None else {}
    rig = rig_body_of(cfg, cams)
    cfg, default_note = static_default_dropped(cfg, rig)
    odom = None if cfg.body(rig).is_static else cfg.body(rig).odometry
    topics, names = [c.tagtopic for c in cams], [c.name for c in cams]
    odom_topics = odometry_topics(cfg)  # every moving body's, read in the same pass as the detections
    det = load_bag_detections(bag, topics, names, [c.camera for c in cams], opt.max_bag_bytes, odom_topics)
    if cfg.approximate_sync:
        det = approximate_sync(det)
    if len(det) == 0:
        raise VisposeError(
            "no tag detection on the cameras' tagtopics (" + det.line() + ")",
            path=bag,
            hint="check tagtopic in cameras.yaml",
        )
    prob, stamps, drops, statics = build_rig_problem(det, cfg, cams, extrinsics)
    # hook (vispose.tagslam.flip_risk, both front-ends' one call): minimum_tag_area drops;
    # minimum_viewing_angle, ambiguity_angle_threshold / max_ambiguity_ratio: initialisation only
    frame_drops = FrameDrops()
    filtered = apply_tagslam_filters(prob.obs, cfg, names, frame_drops)
    prob = replace(prob, obs=filtered.obs)
    links = None if odom is None else odometry_links(det.odometry, odom, stamps, cfg.approximate_sync, bag)
    if links is not None:
        prob.odometry = links.links
    odometry_lines = moving_odometry(cfg, prob, det.odometry, stamps, cfg.approximate_sync, bag)
    timings["read"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    init, anchor = _initial(init_view(prob, filtered), opt, tagslam_config)
    timings["init"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    ropt = RigOptions(
        pixel_noise=opt.pixel_noise or cfg.pixel_noise,
        huber_k=1.5 if opt.robust else None,
        drop_rms_px=opt.drop_rms_px if opt.robust else None,
        covariances=opt.covariances,
    )
    # hook (vispose.tagslam.amnesia): amnesia, or fake odometry, as the config asks
    motion = _rig_motion(cfg, rig, prob)
    result, prob, motion_lines = solve_tagslam(
        cfg, prob, init, ropt, motion, links is not None, len(stamps), names, frame_drops, filtered.withheld
    )
    timings["solve"] = time.perf_counter() - t2
    run = BagRunResult(cfg, cams, extrinsics, rig, statics, stamps, prob, result, drops, timings, anchor, det.line())
    run.odometry_line = "" if links is None else links.line()
    run.thrown = list(frame_drops.stamps)
    _place_static_rig(run)
    run.notes += default_note + odometry_lines + motion_lines + drop_lines(cfg, frame_drops) + filtered.lines
    run.notes += _unused_notes(cfg, cams, extrinsics, prob)
    check_every_camera_used(names, prob, run.unused)
    if out_dir is not None:
        write_bag_outputs(Path(out_dir), run)
    return run


def _rig_motion(cfg: TagslamConfig, rig: str, prob: RigProblem) -> MotionPrior | None:
    """The rig's motion prior: its fake odometry (:func:`~vispose.tagslam.amnesia.motion_of`).
    Static cameras: none; under ``amnesia`` a camera body without a pose prior is carried from
    stamp to stamp at TagSLAM's bolt alone (a zero motion: ``copyPosesAndReset`` carries every body
    but a static one with a pose prior)."""
    if not prob.static_rig:
        return motion_of(cfg, rig)
    return MotionPrior((0.0, 0.0)) if cfg.amnesia and cfg.body(rig).pose is None else None


def _place_static_rig(run: BagRunResult) -> None:
    """Static cameras: their body's solved pose (every ``x(s)`` is one) as that static body's
    ``map_T_body``, for ``poses.yaml`` (where no tag of its own already placed it)."""
    st = run.result.state
    k = run.static_bodies.index(run.rig_body) if run.problem.static_rig else -1
    if k >= 0 and k not in st.map_T_body and st.map_T_rig:
        st.map_T_body[k] = st.map_T_rig[min(st.map_T_rig)]


def _unused_notes(
    cfg: TagslamConfig,
    cams: list[RigCamera],
    extrinsics: dict[str, Extrinsic],
    prob: RigProblem,
) -> list[str]:
    """The summary's lines on what the solve leaves out: bodies never seen, and which camera
    defines the rig frame where none has an extrinsic."""
    notes = []
    unseen = unseen_bodies(cfg, prob)
    if unseen:
        notes.append("bodies with no tag observed (no pose, no tag mapped): " + ", ".join(unseen))
    unposed = [c.name for k, c in enumerate(cams) if k in prob.fixed and c.name not in extrinsics]
    if unposed:  # hook: build_rig_problem fixed this camera at the identity (TagSLAM refuses instead)
        notes.append(
            f"rig frame: {unposed[0]}'s (no camera has an extrinsic in camera_poses.yaml;"
            " the others' extrinsics are estimated relative to it)"
        )
    return notes


__all__ = ["BagOptions", "BagRunResult", "run_tagslam_bag"]
