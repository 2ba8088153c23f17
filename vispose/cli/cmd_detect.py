"""``vispose detect``: the AprilTags the detector finds, and which of them tag SLAM would use."""

from __future__ import annotations

import argparse
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from vispose.cli.framework import add_camera, add_output, add_tag_detection, add_workers, tag_detection, workers
from vispose.cli.paths import FOLDER, add_input, declare, folder_kind, json_format_kind

#: an overlay folder: one an earlier run marked (a folder of images is not one, it may be a
#: sequence's frames)
OVERLAYS = folder_kind("folder of detection overlays")
#: ``-o``: a detections file (its ``format``), never another JSON object (a project, a COCO file)
DETECTIONS = json_format_kind(
    "detections file written by vispose detect", "format", "vispose detections"
)  # vispose.tagslam.detect_report.DETECTIONS_FORMAT (not imported here: cv2)

if TYPE_CHECKING:
    from vispose.tagslam.detect_report import DetectionRecord

NAME = "detect"
HELP = (
    "the AprilTags the detector finds at the tag SLAM settings (id, bit errors, corners, and the "
    "filter that would drop each); JSON and overlay images"
)
EXAMPLE = "vispose detect seq/images --camera seq/camchain.yaml -o detections.json --overlay seq/detect_overlay"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["images"], kind=FOLDER, metavar="IMAGE_OR_DIR", help="an image, or a folder of frames")
    add_camera(
        parser,
        required=False,
        help="calibration (any supported format): fisheye corner refinement and the off-axis filter",
    )
    add_input(
        parser,
        ["--tags"],
        metavar="FILE",
        help="tags file (tags.yaml, tagslam.yaml): its family, and the ids it ignores",
    )
    add_input(
        parser,
        ["--aprilgrid"],
        metavar="FILE",
        help="Kalibr's aprilgrid.yaml (in place of --tags): the aprilgrid detector, and the board's ids",
    )
    parser.add_argument("--family", help="tag family (default: the tags file's, else tag36h11)")
    add_output(parser, required=False, metavar="JSON", help="write every detection to this JSON file", kind=DETECTIONS)
    overlay = parser.add_argument(
        "--overlay", metavar="DIR", help="write each image with its detections drawn into DIR"
    )
    declare(parser, overlay, output=OVERLAYS)
    add_workers(parser, "tag detection processes")
    add_tag_detection(parser)


def _paths(target: str) -> list[Path]:
    from vispose.errors import VisposeError
    from vispose.sequence import ImageSequence

    p = Path(target)
    if p.is_dir():
        seq = ImageSequence.from_folder(p)
        return [seq.path(i) for i in range(len(seq))]
    if not p.is_file():
        raise VisposeError("no such image or folder", path=p, hint="give an image file or a folder of frames")
    return [p]


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from vispose.camera.files import load_camera
    from vispose.errors import VisposeError
    from vispose.tagslam.aprilgrid import load_aprilgrid
    from vispose.tagslam.config import load_tags_config
    from vispose.tagslam.detect import check_frames, detect_images
    from vispose.tagslam.detect_report import detection_records, overlay_names, save_detections_json, summary_lines
    from vispose.tagslam.filters import FilterSettings

    if args.tags and args.aprilgrid:
        raise VisposeError("--aprilgrid and --tags exclude each other", hint="give one of them")
    detector, filter_kwargs = tag_detection(args)
    filters = FilterSettings(**filter_kwargs)
    camera = load_camera(args.camera, args.camera_name) if args.camera else None
    keep_id = lambda t: True  # noqa: E731
    family = args.family or "tag36h11"
    grid = False
    if args.tags or args.aprilgrid:
        cfg = load_aprilgrid(args.aprilgrid).tag_config() if args.aprilgrid else load_tags_config(args.tags)
        family = args.family or cfg.family
        keep_id = lambda t: cfg.size_of(t) is not None  # noqa: E731
        grid = cfg.aprilgrid
    detector = replace(detector, family=family, aprilgrid=grid)
    paths = _paths(args.images)
    overlays = overlay_names(paths, Path(args.overlay)) if args.overlay else {}
    frames = detect_images(paths, detector, workers=workers(args), camera=camera)
    check_frames(frames, camera, Path(args.images))  # none readable, or none of the calibration's size
    records = detection_records(frames, filters, keep_id, camera)
    if args.output:
        save_detections_json(args.output, records, frames, detector, filters)
    drawn = _write_overlays(Path(args.overlay), overlays, records) if args.overlay else 0
    if not args.quiet:
        lines = summary_lines(records, frames)
        print("\n".join(lines if len(lines) <= 60 else [*lines[:20], "...", *lines[-21:]]))
        if args.output:
            print(f"wrote {args.output}")
        if args.overlay:
            missing = len(paths) - drawn
            none = f" ({missing} unreadable image{'s have' if missing > 1 else ' has'} none)" if missing else ""
            print(f"wrote {drawn} overlays to {args.overlay}{none}")
    return 0


def _write_overlays(folder: Path, overlays: Mapping[Path, Path], records: Sequence[DetectionRecord]) -> int:
    """Draw each readable image's detections to its overlay (:func:`overlay_names`); how many were drawn."""
    import cv2

    from vispose.errors import VisposeError
    from vispose.io_utils import save_bytes
    from vispose.progress import progress
    from vispose.sequence import load_image
    from vispose.tagslam.detect_report import draw_detections

    folder.mkdir(parents=True, exist_ok=True)
    by_image: dict[str, list[DetectionRecord]] = {}
    for r in records:
        by_image.setdefault(r.image, []).append(r)
    drawn = 0
    for p in progress(list(overlays), desc="overlays", unit="img"):
        try:
            image = load_image(p)
        except VisposeError:
            continue  # reported in the summary, and counted
        ok, buf = cv2.imencode(".png", draw_detections(image, by_image.get(p.name, [])))
        if not ok:
            raise RuntimeError(f"cv2 could not encode the overlay of {p.name}")
        save_bytes(overlays[p], buf.tobytes())
        drawn += 1
    return drawn
