"""``uwhandles demo``: the whole pipeline on a synthetic sequence, with nothing but the package.

Generates a synthetic fisheye sequence (``uwhandles.synth``), runs vispose's tag SLAM, creates a
project whose objects are placed from the known object map (as an annotator would have aligned
them), exports COCO and BOP, compares with the ground truth and writes a contact sheet. It lives
in the toolkit because it uses both packages; ``vispose`` itself never imports ``uwhandles``.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vispose.cli.framework import add_output, add_workers, workers

if TYPE_CHECKING:
    from vispose.camera import CameraModel

from uwhandles.cli.cmd_synth import holds_synthetic_sequence
from vispose.cli.paths import PROJECT, folder_kind

NAME = "demo"
HELP = "generate a synthetic sequence, run tag SLAM, build a project, export COCO + BOP and report accuracy"
EXAMPLE = "uwhandles demo -o vispose-demo --preset demo --workers 2"


#: Frames whose tag corners fit worse than this (px RMS) are excluded from the demo's project.
DEMO_MAX_RMS_PX = 2.0


def _holds_demo_input(folder: Path) -> bool:
    """A demo folder of an earlier release, or one prepared with its synthetic sequence (which
    the demo reuses): ``sequence/`` is a synthetic sequence, or ``demo.vispose.json`` a project."""
    return holds_synthetic_sequence(folder / "sequence") or PROJECT.recognize(folder / "demo.vispose.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_output(
        parser,
        required=False,
        default="vispose-demo",
        metavar="DIR",
        help="output folder (default ./vispose-demo)",
        legacy=["--out"],
        kind=folder_kind("demo folder", ("demo.vispose.json",), _holds_demo_input),
    )
    parser.add_argument("--preset", default="demo", choices=("demo", "tiny"), help="synthetic preset (tiny: quick)")
    parser.add_argument("--frames", type=int, metavar="N", help="number of frames (default: the preset's)")
    add_workers(parser, "processes for tag detection and export")
    parser.add_argument("--regenerate", action="store_true", help="regenerate the sequence even if DIR holds one")
    parser.add_argument("--every", type=int, metavar="N", help="contact sheet: every N-th frame (default: 12 frames)")
    parser.add_argument(
        "--gui", action="store_true", help="open the annotator on the project afterwards (needs a display)"
    )


def _sequence(args: argparse.Namespace, seq: Path) -> None:
    """Step 1: the synthetic sequence in ``seq`` (kept when it is already there)."""
    from uwhandles.synth import generate
    from vispose.progress import say

    if args.regenerate or not (seq / "ground_truth" / "objects.yaml").is_file():
        say(f"[1/5] generating the {args.preset!r} synthetic sequence into {seq}")
        generate(seq, preset=args.preset, frames=args.frames)
    else:
        say(f"[1/5] reusing the sequence in {seq} (--regenerate to make a new one)")


def _tagslam(n_workers: int, seq: Path, camera: CameraModel, slam_dir: Path) -> Any:
    """Step 2: tag SLAM over the sequence's images into ``slam_dir``."""
    from vispose.progress import say
    from vispose.tagslam.api import TagSlamOptions, run_tagslam

    say("[2/5] tag SLAM")
    # the defaults fit any image size (pixel thresholds scale with the image, small tags are
    # searched at full resolution)
    options = TagSlamOptions(workers=n_workers)
    return run_tagslam(seq / "images", camera, seq / "tags.yaml", slam_dir, options)


def _project(seq: Path, slam_dir: Path, slam_result: Any) -> tuple[Any, list[Any]]:
    """Step 3: the project, each object placed by its mount-plate tags; returns it and the anchoring."""
    from vispose.progress import say
    from vispose.project import load_objects_yaml, new_project
    from vispose.project.anchoring import align_objects_to_tag_map, load_tag_map_yaml

    say("[3/5] project from the known object map, placed by each object's mount-plate tags")
    # As in the paper's data collection, each handle's pose follows from the tags on its mount
    # plate: re-express the known object map in tag SLAM's frame through those tags.
    known_objects = load_objects_yaml(seq / "ground_truth" / "objects.yaml")
    anchored = align_objects_to_tag_map(
        known_objects, load_tag_map_yaml(seq / "ground_truth" / "tags.yaml"), slam_result.world_T_tag
    )
    placed = [dict(o, world_T_obj=a.world_T_obj) for o, a in zip(known_objects, anchored, strict=True)]
    project = new_project(
        seq / "images",
        seq / "camchain.yaml",
        slam_dir / "camera_poses.csv",
        quality=slam_dir / "quality.csv",
        exclude_bad_quality=False,  # tag SLAM's flags are shown in the summary; bad fits are excluded
        max_rms=DEMO_MAX_RMS_PX,
        models=seq / "models.yaml",
        objects=placed,
        name="demo",
        annotator="uwhandles demo",
    )
    return project, anchored


def _accuracy(seq: Path, slam_dir: Path, ann_file: Path) -> tuple[Any, Any]:
    """Tag SLAM's camera poses and the exported boxes against the generator's ground truth."""
    from uwhandles.metrics.groundtruth import compare_boxes, compare_camera_poses, load_visibility_csv
    from vispose.io_utils import load_json
    from vispose.poses import load_pose_csv

    slam = compare_camera_poses(
        load_pose_csv(slam_dir / "camera_poses.csv"), load_pose_csv(seq / "ground_truth" / "camera_poses.csv")
    )
    boxes = compare_boxes(load_json(ann_file), load_visibility_csv(seq / "ground_truth" / "visibility.csv"))
    return slam, boxes


def _report(
    seq: Path, slam_dir: Path, project: Any, summary: Any, anchored: list[Any], slam: Any, boxes: Any, seconds: float
) -> dict[str, Any]:
    """The ``summary.json`` of the demo."""
    import math

    from vispose.project import load_quality_csv
    from vispose.sequence import ImageSequence

    return {
        "frames": len(ImageSequence.from_folder(seq / "images")),
        "frames_posed_by_tagslam": slam.frames,
        "frames_flagged_by_tagslam": sum(1 for q in load_quality_csv(slam_dir / "quality.csv").values() if q.flagged),
        "frames_excluded": len(project.excluded_frames),
        "frames_exported": summary.frames,
        "annotations": summary.annotations,
        "annotations_ignored": summary.ignored,
        "tagslam_translation_error_mm": {
            "median": 1000 * slam.median_translation_m,
            "max": 1000 * slam.max_translation_m,
        },
        "tagslam_rotation_error_deg": {
            "median": math.degrees(slam.median_rotation_rad),
            "max": math.degrees(slam.max_rotation_rad),
        },
        "objects_placed_by_own_plate_tags": sum(1 for a in anchored if a.from_plate),
        "box_iou_vs_ground_truth": {"matched": boxes.matched, "median": boxes.median_iou, "min": boxes.min_iou},
        "boxes_missing_vs_ground_truth": boxes.missing,
        "boxes_extra_vs_ground_truth": boxes.extra,
        "seconds": round(seconds, 1),
    }


def _summary_lines(
    out: Path, report: dict[str, Any], slam: Any, boxes: Any, project_file: Path, ann_file: Path, sheet: Path
) -> list[str]:
    """The demo's closing lines on stdout."""
    import math

    return [
        f"VisPose demo in {out}/",
        f"  frames: {report['frames']} ({slam.frames} posed by tag SLAM, {report['frames_flagged_by_tagslam']} "
        f"flagged by its quality check, {report['frames_excluded']} excluded for corner RMS > "
        f"{DEMO_MAX_RMS_PX:g} px, {report['frames_exported']} exported)",
        f"  annotations: {report['annotations']} ({report['annotations_ignored']} below min visibility, marked ignore)",
        f"  tag-SLAM camera error vs ground truth: median {1000 * slam.median_translation_m:.1f} mm / "
        f"{math.degrees(slam.median_rotation_rad):.2f} deg, max {1000 * slam.max_translation_m:.1f} mm / "
        f"{math.degrees(slam.max_rotation_rad):.2f} deg",
        f"  box IoU vs ground truth: median {boxes.median_iou:.3f}, min {boxes.min_iou:.3f} over {boxes.matched} boxes "
        f"({boxes.missing} missing, {boxes.extra} extra)",
        f"  wrote {project_file}, {ann_file}, {out / 'bop'}/, {sheet}, {out / 'summary.json'}",
        f"  next: vispose annotate {project_file}",
    ]


def _open_gui(project_file: Path) -> int:
    """``--gui``: the annotator on the demo's project, when there is a display to open it on."""
    import importlib.util
    import os
    import subprocess
    import sys

    from vispose.progress import say

    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if importlib.util.find_spec("vispose.cli.cmd_annotate") is None:
        say("--gui: the annotator is not installed in this build")
    elif not has_display:
        say("--gui: no display (DISPLAY / WAYLAND_DISPLAY unset); run `vispose annotate` on a desktop")
    else:
        return subprocess.call([sys.executable, "-m", "vispose", "annotate", str(project_file)])
    return 0


def run(args: argparse.Namespace) -> int:
    import time

    from vispose.camera.files import load_camera
    from vispose.export import export_coco
    from vispose.export.contact_sheet import contact_sheet
    from vispose.io_utils import save_json
    from vispose.progress import say
    from vispose.project import save_project

    n_workers = workers(args)
    out = Path(args.output)
    seq = out / "sequence"
    t0 = time.perf_counter()
    _sequence(args, seq)
    slam_dir = out / "tagslam"
    slam_result = _tagslam(n_workers, seq, load_camera(seq / "camchain.yaml"), slam_dir)
    project, anchored = _project(seq, slam_dir, slam_result)
    project_file = out / "demo.vispose.json"
    save_project(project, project_file)
    say("[4/5] export COCO + BOP")
    ann_file = out / "annotations.json"
    summary = export_coco(project, ann_file, bop_dir=out / "bop", workers=n_workers)
    say("[5/5] contact sheet")
    sheet = out / "contact_sheet.png"
    contact_sheet(ann_file, seq / "images", sheet, every=args.every, tile_width=400)
    slam, boxes = _accuracy(seq, slam_dir, ann_file)
    report = _report(seq, slam_dir, project, summary, anchored, slam, boxes, time.perf_counter() - t0)
    save_json(out / "summary.json", report)
    print("\n".join(_summary_lines(out, report, slam, boxes, project_file, ann_file, sheet)))
    return _open_gui(project_file) if args.gui else 0
