"""``run_tagslam``: detect, initialise, optimise, assess, write (the whole tag SLAM pipeline)."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.sequence import ImageSequence
from vispose.tagslam.bodies import hamming_limit
from vispose.tagslam.config import TagConfig, load_tags_config
from vispose.tagslam.detect import (
    CACHE_NAME,
    FrameDetections,
    RawDetection,
    aprilgrid_hint,
    check_frames,
    detect_images,
)
from vispose.tagslam.detector import DetectorSettings
from vispose.tagslam.filters import FilterReport, FilterSettings, drop_reasons, filter_detections
from vispose.tagslam.flip_risk import folder_filters
from vispose.tagslam.graph import FolderConfig, GraphOptions, GraphResult, solve_graph
from vispose.tagslam.init import InitOptions, InitResult, initialize
from vispose.tagslam.observations import Observations, build_observations
from vispose.tagslam.quality import FrameQuality, assess_frames, interpolate_missing
from vispose.typing import F64


@dataclass(frozen=True)
class TagSlamOptions(FilterSettings):
    """Settings of :func:`run_tagslam`: the detection filters (:class:`FilterSettings`, declared
    there once), the detector's (:class:`DetectorSettings`; its family comes from the tags file)
    and the rest of the pipeline's."""

    workers: int = 1
    detector: DetectorSettings = field(default_factory=DetectorSettings)
    pixel_noise: float = 1.0
    drop_rms_px: float = 3.0
    drop_single_corners: bool = True  # one displaced corner explains the error: drop only that corner
    motion_sigmas: tuple[float, float] | None = None  # smooth-motion prior (m, rad per frame), off by default
    interpolate: bool = False
    flag_rms_px: float = 2.0
    flag_position_sigma_m: float = 0.02
    flag_rotation_sigma_deg: float = 1.0
    tag_map: Path | None = None
    use_cache: bool = True
    init: InitOptions = field(default_factory=InitOptions)


@dataclass
class TagSlamResult:
    images: list[str]
    world_T_cam: dict[str, F64]  # posed frames (interpolated ones included, marked in quality)
    world_T_tag: dict[int, F64]
    tag_sizes: dict[int, float]
    tag_cov: dict[int, F64]
    quality: list[FrameQuality]
    unreadable: list[tuple[str, str]]
    unposed: list[str]
    unmapped_tags: list[int]
    unconstrained: list[str]
    never_placed: list[int]  # tags without a pose, seen only in frames whose pose was ambiguous
    filters: FilterReport
    observations: Observations
    graph: GraphResult
    timings: dict[str, float]
    hint: str | None = None  # frames that look like a Kalibr aprilgrid read by the plain detector
    not_used: tuple[str, ...] = ()  # settings of a TagSLAM tags file this front-end does not apply
    filter_lines: tuple[str, ...] = ()  # what TagSLAM's observation filters dropped or withheld (flip_risk)

    def summary(self) -> str:
        n = len(self.images)
        posed = sum(1 for q in self.quality if not math.isnan(q.rms_px))
        interp = sum(1 for q in self.quality if q.interpolated)
        flagged = sum(1 for q in self.quality if q.flag)
        rms = [q.rms_px for q in self.quality if not math.isnan(q.rms_px)]
        lines = [
            f"frames: {n}, posed {posed}" + (f" (+{interp} interpolated)" if interp else "") + f", flagged {flagged}",
            f"tags mapped: {len(self.world_T_tag)}, observations used {int(self.graph.used.sum())}"
            f" of {len(self.observations)}",
            f"corner RMS: median {np.median(rms):.3f} px, max {np.max(rms):.3f} px" if rms else "corner RMS: -",
            f"time: detect {self.timings.get('detect', 0):.1f} s, solve {self.timings.get('solve', 0):.2f} s",
        ]
        for body, poses in self.graph.world_T_body.items():  # moving bodies of the tags file
            lines.append(self._body_line(body, len(poses), n))
        dropped = self.filters.dropped_text()
        if dropped:
            lines.append("detections dropped: " + dropped)
        lines += self.filter_lines
        if self.unreadable:
            lines.append(
                f"unreadable images ({len(self.unreadable)}): " + ", ".join(n for n, _ in self.unreadable[:10])
            )
        if self.unposed:
            lines.append(f"frames without pose ({len(self.unposed)}): " + ", ".join(self.unposed[:10]))
        never = set(self.never_placed)
        if never:
            lines.append(
                "never placed (seen only in frames whose pose was ambiguous): "
                + ", ".join(f"tag {t}" for t in sorted(never)[:20])
            )
        unmapped = [t for t in self.unmapped_tags if t not in never]
        if unmapped:
            lines.append("tags not connected to the anchor: " + ", ".join(map(str, unmapped)))
        rest = [u for u in self.unconstrained if _removed_tag(u) not in never]
        if rest:
            lines.append("unconstrained (removed): " + ", ".join(rest[:10]))
        if self.hint:
            lines.append(self.hint)
        if self.not_used:
            lines.append(
                "tags file settings not used by the image-folder front-end (the bag front-end's): "
                + ", ".join(self.not_used)
            )
        return "\n".join(lines)

    def _body_line(self, body: str, posed: int, n: int) -> str:
        """The summary line of one moving body: frames posed, frames without a pose. Every pose
        is written, however weakly held: the rule for weak poses is the annotation project's
        (``vispose project new --body-poses DIR --max-body-sigma MM DEG``), which reads each
        pose's sigma seen from the camera from ``trajectory_<body>_sigma.csv``."""
        line = f"moving body {body}: posed in {posed} of {n} frames"
        if posed < n:
            line += f", {n - posed} without a pose (no tag of it used there)"
        return line


def _removed_tag(entry: str) -> int | None:
    """The tag id of a graph removal entry (``"tag 9"``, ``"tag 9 (all observations rejected)"``)."""
    words = entry.split()
    return int(words[1]) if len(words) >= 2 and words[0] == "tag" and words[1].isdigit() else None


def _never_placed(obs: Observations, init: InitResult, graph: GraphResult) -> list[int]:
    """Tags left without a pose whose every frame had an ambiguous (or no) initial pose."""
    out = []
    for t in sorted({int(t) for t in obs.tag} - set(graph.world_T_tag) - set(graph.body_T_tag)):
        frames = {int(f) for f in obs.frame[obs.tag == t]}
        if all(f not in init.frames or init.frames[f].ambiguous for f in frames):
            out.append(t)
    return out


def _no_usable_detection(
    folder: Path, frames: list[FrameDetections], report: FilterReport, family: str
) -> VisposeError:
    """The error when every detection was dropped (or none was made): what each filter dropped
    and the flag that changes it."""
    n = sum(len(fd.detections) for fd in frames)
    if n == 0:
        return VisposeError(
            f"no {family} tag was detected in any image",
            path=folder,
            hint=aprilgrid_hint(frames)
            or "check the tag family in the tags file; try `vispose detect` on a frame, or --decimate 1",
        )
    return VisposeError(
        f"no usable tag detection in any image: all {n} detections were dropped: " + report.dropped_text(with_fix=True),
        path=folder,
        hint="`vispose detect` lists every detection and the filter that drops it",
    )


def _known_never_seen(
    cfg: TagConfig, seen: list[int], frames: list[FrameDetections], camera: CameraModel, opt: FilterSettings
) -> VisposeError:
    """The error when no tag of known pose (the anchor) is seen: the world frame is undefined;
    where the detector did find it, what each filter dropped."""
    shown = ", ".join(map(str, seen[:30])) + (" ..." if len(seen) > 30 else "")
    dropped = FilterReport()
    for fd in frames:
        if fd.size == (camera.width, camera.height):
            reasons = drop_reasons(fd.detections, opt, lambda t: cfg.size_of(t) is not None, camera=camera)
            for d, why in zip(fd.detections, reasons):
                if d.tag_id in cfg.known:
                    dropped.add(why)
    if cfg.anchor_id is not None and len(cfg.known) == 1:
        what = f"the anchor tag {cfg.anchor_id} is never seen (with a usable detection) in any image"
    else:
        ids = ", ".join(map(str, sorted(cfg.known)[:20]))
        what = f"no tag of known pose ({ids}) is seen (with a usable detection) in any image"
    why = dropped.dropped_text(with_fix=True)
    return VisposeError(
        f"{what}, so the world frame is undefined" + (f"; its detections were dropped: {why}" if why else ""),
        path=cfg.source,
        key="anchor",
        hint=f"make a tag that is seen the anchor (anchor: {{id: N}}); tags seen: {shown}",
    )


def _observations(
    frames: list[FrameDetections], camera: CameraModel, cfg: TagConfig, opt: TagSlamOptions, folder: Path
) -> tuple[Observations, dict[int, float], list[tuple[str, str]], FilterReport]:
    """The filtered tag observations of the detected ``frames``, the sizes of the tags seen,
    the unreadable (or wrongly sized) images with the reason, and what the filters dropped."""
    wrong_size = check_frames(frames, camera, folder)
    unreadable = [(fd.name, fd.error) for fd in frames if fd.error]
    unreadable += wrong_size
    skip = {n for n, _ in wrong_size}
    report = FilterReport()
    per_frame = [
        []
        if fd.name in skip
        else tagslam_hamming(
            filter_detections(fd, camera, opt, lambda t: cfg.size_of(t) is not None, report), cfg, report
        )
        for fd in frames
    ]
    sizes = {d.tag_id: float(cfg.size_of(d.tag_id)) for dets in per_frame for d in dets}  # type: ignore[arg-type]
    obs, _ = build_observations(per_frame, sizes, camera)
    if len(obs) == 0:
        raise _no_usable_detection(folder, frames, report, cfg.family)
    return obs, sizes, unreadable, report


def tagslam_hamming(dets: list[RawDetection], cfg: TagConfig, report: FilterReport) -> list[RawDetection]:
    """``dets`` less those above a TagSLAM tags file's ``max_hamming_distance`` for their tag's body
    (:func:`~vispose.tagslam.bodies.hamming_limit`, the bag front-end's rule), counted in ``report``
    as bit-error drops; ``dets`` as they are for a tags file of ours."""
    ts = cfg.tagslam
    if ts is None:
        return dets
    out = []
    for d in dets:
        if d.hamming > hamming_limit(ts, ts.body_of_tag(d.tag_id)):
            report.hamming += 1
            report.kept -= 1
        else:
            out.append(d)
    return out


def _detector_settings(opt: TagSlamOptions, cfg: TagConfig) -> DetectorSettings:
    """The run's detector: the tags file's family (an aprilgrid's own detector), decoding as many
    bit errors as the filter keeps."""
    return replace(
        opt.detector,
        family=cfg.family,
        max_hamming=max(opt.detector.max_hamming, opt.max_hamming),
        aprilgrid=cfg.aprilgrid or opt.detector.aprilgrid,
    )


@dataclass
class FolderSolve:
    """The folder front-end's solve of its observations: ``obs`` those TagSLAM's filters leave
    (``graph.used`` is per row of it), the initial and final states, the filters' summary lines."""

    obs: Observations
    init: InitResult
    graph: GraphResult
    filter_lines: list[str]


def solve_folder(
    obs: Observations, camera: CameraModel, cfg: TagConfig, opt: TagSlamOptions, n_frames: int | None = None
) -> FolderSolve:
    """The folder front-end after detection: a TagSLAM tags file's observation filters, the same
    call as the bag path's (:func:`~vispose.tagslam.flip_risk.apply_tagslam_filters`), then
    :func:`solve_observations` on what they leave, solved as the bag path solves
    (:class:`~vispose.tagslam.graph.FolderConfig`: amnesia, fake odometry, max_subgraph_error)
    over ``n_frames`` frames (default: up to the last one observed)."""
    filtered, lines = folder_filters(obs, cfg.tagslam, "camera")
    config = None if cfg.tagslam is None else FolderConfig(cfg.tagslam, filtered.withheld[0], n_frames)
    init, graph = solve_observations(filtered.obs[0], camera, cfg, opt, filtered.init_obs[0], config)
    return FolderSolve(filtered.obs[0], init, graph, lines + graph.notes)


def solve_observations(
    obs: Observations,
    camera: CameraModel,
    cfg: TagConfig,
    opt: TagSlamOptions,
    init_obs: Observations | None = None,
    tagslam: FolderConfig | None = None,
) -> tuple[InitResult, GraphResult]:
    """The solve of ``obs``: initial poses from the tags of known pose that are seen (at least one
    must be) on ``init_obs`` (``obs`` as initialisation sees them, :func:`solve_folder`; default
    ``obs``), then the one solver (:func:`~vispose.tagslam.graph.solve_graph`: one camera over
    the static map of ``cfg``). Frames are keyed by their index in the folder."""
    known_seen = [t for t in cfg.known if np.any(obs.tag == t)]
    known_T = {t: cfg.known[t].world_T_tag for t in known_seen}
    seen = obs if init_obs is None else init_obs
    static = seen.subset(~np.isin(seen.tag, list(cfg.moving))) if cfg.moving else seen  # moving bodies: the solver's
    init: InitResult = initialize(static, known_T, camera, opt.init)
    known_noise = {
        t: (cfg.known[t].world_T_tag, cfg.known[t].position_noise, cfg.known[t].rotation_noise) for t in known_seen
    }
    gopt = GraphOptions(
        pixel_noise=opt.pixel_noise,
        drop_rms_px=opt.drop_rms_px,
        drop_single_corners=opt.drop_single_corners,
        motion_sigmas=opt.motion_sigmas,
    )
    return init, solve_graph(
        obs, camera, init.world_T_cam, init.world_T_tag, known_noise, gopt, cfg.moving, cfg.body_tags, tagslam
    )


def run_tagslam(
    images_dir: str | Path,
    camera: CameraModel | str | Path,
    tags_config: TagConfig | str | Path,
    out_dir: str | Path | None,
    options: TagSlamOptions | None = None,
) -> TagSlamResult:
    """Camera poses of every frame in ``images_dir`` from the AprilTags it shows.

    ``camera`` is a camera model (vispose.camera) or a calibration file; ``tags_config`` a
    :class:`TagConfig` or a tags file (:func:`load_tags_config`). With ``out_dir`` the outputs
    (:mod:`vispose.tagslam.outputs`) and the detection cache are written there.
    """
    opt = options or TagSlamOptions()
    if isinstance(camera, (str, Path)):
        from vispose.camera.files import load_camera

        camera = load_camera(camera)
    cfg = tags_config if isinstance(tags_config, TagConfig) else load_tags_config(tags_config, opt.tag_map)
    seq = ImageSequence.from_folder(images_dir)
    out = Path(out_dir) if out_dir is not None else None
    timings: dict[str, float] = {}

    t0 = time.perf_counter()
    settings = _detector_settings(opt, cfg)
    cache = out / CACHE_NAME if (out is not None and opt.use_cache) else None
    frames = detect_images(
        [seq.path(i) for i in range(len(seq))], settings, workers=opt.workers, cache_path=cache, camera=camera
    )
    timings["detect"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    obs, sizes, unreadable, report = _observations(frames, camera, cfg, opt, seq.folder)
    known_seen = [t for t in cfg.known if t in sizes]
    if not known_seen:
        raise _known_never_seen(cfg, sorted({int(t) for t in obs.tag}), frames, camera, opt)
    solved = solve_folder(obs, camera, cfg, opt, len(seq))
    obs, init, graph = solved.obs, solved.init, solved.graph
    timings["solve"] = time.perf_counter() - t1

    quality = assess_frames(seq.frames, obs, init, graph, camera, opt)
    world_T_cam = {seq.frames[f]: T for f, T in sorted(graph.world_T_cam.items())}
    if opt.interpolate:
        world_T_cam = interpolate_missing(seq.frames, world_T_cam, quality)
    unposed = [q.image for q in quality if q.image not in world_T_cam]
    result = TagSlamResult(
        list(seq.frames),
        world_T_cam,
        dict(graph.world_T_tag),
        {t: sizes[t] for t in graph.world_T_tag if t in sizes},
        dict(graph.tag_cov),
        quality,
        unreadable,
        unposed,
        list(init.unmapped_tags),
        list(graph.unconstrained),
        _never_placed(obs, init, graph),
        report,
        obs,
        graph,
        timings,
        aprilgrid_hint(frames),
        cfg.not_used,
        tuple(solved.filter_lines),
    )
    if out is not None:
        from vispose.tagslam.outputs import write_outputs

        write_outputs(out, result, camera)
    return result


__all__ = [
    "FolderSolve",
    "TagSlamOptions",
    "TagSlamResult",
    "run_tagslam",
    "solve_folder",
    "solve_observations",
    "tagslam_hamming",
]
