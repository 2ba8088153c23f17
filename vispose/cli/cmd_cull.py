"""``vispose cull``: drop frames (by index, or by tag-SLAM quality) from an exported COCO file."""

from __future__ import annotations

import argparse

from vispose.cli.framework import add_allow_outside, add_output, number
from vispose.cli.paths import COCO, add_input

NAME = "cull"
HELP = "remove frames and their annotations from an exported COCO file, by index or by tag-SLAM quality"
EXAMPLE = "vispose cull annotations.json --frames 10-20,33 --from-quality slam/quality.csv --max-rms 2.0 -o culled.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["annotations"], metavar="annotations.json", help="COCO file written by vispose export")
    parser.add_argument("--frames", default="", metavar="RANGES", help="frame indices to remove, e.g. 10-20,33")
    add_input(parser, ["--from-quality"], metavar="quality.csv", help="remove the frames tag SLAM flagged")
    parser.add_argument(
        "--max-rms",
        type=number("--max-rms", min=0),
        metavar="PX",
        help="with --from-quality: also remove frames with RMS > PX",
    )
    add_output(parser, metavar="culled.json", help="COCO file to write", kind=COCO)
    add_allow_outside(parser, "an info.image_root outside its COCO file's folder", "COCO files")


def run(args: argparse.Namespace) -> int:
    from vispose.errors import VisposeError
    from vispose.export.coco_read import dataset_to_dict, load_coco
    from vispose.export.cull import cull_coco, parse_frame_ranges
    from vispose.io_utils import save_json
    from vispose.progress import say
    from vispose.project.quality import load_quality_csv

    if args.max_rms is not None and not args.from_quality:
        raise VisposeError("--max-rms needs --from-quality", key="--max-rms")
    frames = parse_frame_ranges(args.frames)
    if not frames and not args.from_quality:
        raise VisposeError("nothing to cull", hint="give --frames and/or --from-quality")
    coco = dataset_to_dict(load_coco(args.annotations, require_poses=False))
    quality = load_quality_csv(args.from_quality) if args.from_quality else None
    try:
        culled, removed = cull_coco(coco, frames, quality, args.max_rms)
    except VisposeError as e:  # the frames asked for against those of this file: name it
        raise VisposeError(e.message, path=args.annotations, key=e.key, hint=e.hint) from None
    from pathlib import Path

    from vispose.export.coco import image_root_note, rebase_image_root, rebase_model_files

    dst = Path(args.output).absolute().parent
    culled["info"] = rebase_image_root(culled.get("info"), args.annotations, dst, allow_outside=args.allow_outside)
    culled["categories"] = rebase_model_files(culled.get("categories"), args.annotations, dst)
    save_json(args.output, culled)
    note = image_root_note(args.output, culled["info"])
    if note:
        say(note)
    say(
        f"removed {len(removed)} of {len(coco['images'])} images and "
        f"{len(coco['annotations']) - len(culled['annotations'])} annotations; wrote {args.output}"
    )
    return 0
