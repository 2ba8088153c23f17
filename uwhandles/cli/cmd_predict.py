"""``uwhandles predict``: 6D poses from a trained SilhoNet-Fisheye checkpoint (ground-truth or given ROIs)."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.framework import add_allow_outside, add_output
from vispose.cli.paths import JSON_LIST, ROOT, Input, add_input, coco_image_folders

NAME = "predict"
HELP = "predict camera-frame 6D poses for the ROIs of a COCO file with a trained checkpoint (then: uwhandles eval)"
EXAMPLE = "uwhandles predict --checkpoint runs/perspective/best.pt test.json --images data/ -o predictions.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["annotations"], type=Path, help="COCO file whose annotated boxes are the ROIs (as in the paper)")
    add_input(parser, ["--checkpoint"], required=True, type=Path, help="RUNDIR/best.pt (or last.pt) of uwhandles train")
    add_input(
        parser,
        ["--images"],
        kind=ROOT,
        type=Path,
        help="folder the file_name entries are relative to (default: the folder the file records as info.image_root)",
    )
    add_output(
        parser,
        type=Path,
        metavar="FILE",
        help="predictions JSON list (the format uwhandles eval reads)",
        legacy=["--out"],
        kind=JSON_LIST,
    )
    add_input(
        parser,
        ["--rois"],
        type=Path,
        help="detections [{image_id, category_id, bbox, score}] to use instead of the annotated boxes",
    )
    parser.add_argument("--device", default="auto", help="auto | cpu | cuda | cuda:N (default auto)")
    parser.add_argument(
        "--batch-size", type=int, help="images (perspective: ROIs) per batch (default: the training batch size)"
    )
    add_allow_outside(parser, "an info.image_root outside its COCO file's folder", "COCO files")


def named_inputs(args: argparse.Namespace) -> list[Input]:
    """The image folders the COCO file's ``file_name`` entries lie in."""
    return coco_image_folders(args.annotations, args.images)


def run(args: argparse.Namespace) -> int:
    from uwhandles.train import require_torch
    from vispose.errors import VisposeError
    from vispose.progress import say

    if args.batch_size is not None and args.batch_size < 1:
        raise VisposeError("--batch-size must be at least 1")
    from vispose.export.coco import images_dir_for

    images = images_dir_for(args.images, args.annotations, allow_outside=args.allow_outside)
    require_torch()
    from uwhandles.train.predict import predict_file

    preds = predict_file(
        args.checkpoint,
        args.annotations,
        images,
        args.output,
        rois=args.rois,
        device=args.device,
        batch_size=args.batch_size,
    )
    say(f"wrote {len(preds)} predictions to {args.output}")
    return 0
