"""``uwhandles baseline``: image-free reference predictions (box-only translation with box-kNN
orientation, or the constant predictor) in the format ``uwhandles eval`` reads."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.framework import add_output
from vispose.cli.paths import JSON_LIST, add_input

NAME = "baseline"
HELP = "image-free reference predictions from the annotated boxes (--kind box) or per category (--kind constant)"
EXAMPLE = "uwhandles baseline --kind box --train train.json --gt test.json -o box_pred.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--kind",
        choices=("box", "constant"),
        default="box",
        help="box: the ray through the box centre at a distance fitted to the box's angular size per category,"
        " and the R_p of the nearest training boxes; constant: each category's mean training translation and"
        " medoid R_p (default box)",
    )
    add_input(parser, ["--train"], required=True, type=Path, help="training COCO file the references are fitted on")
    add_input(parser, ["--gt"], required=True, type=Path, help="COCO file to predict (its boxes; poses never read)")
    parser.add_argument(
        "--roi-box",
        choices=("bbox", "bbox_amodal"),
        default="bbox_amodal",
        help="which box, as training's roi_box: bbox_amodal (all projected mesh vertices, both presets; default)"
        " or bbox (the visible pixels)",
    )
    parser.add_argument("--k", type=int, default=5, help="training boxes whose medoid R_p --kind box takes (default 5)")
    add_output(
        parser,
        type=Path,
        metavar="FILE",
        help="predictions JSON list (the format uwhandles eval reads)",
        kind=JSON_LIST,
    )


def run(args: argparse.Namespace) -> int:
    from uwhandles.metrics.baselines import baseline_predictions
    from vispose.errors import VisposeError
    from vispose.export.coco_read import load_coco
    from vispose.io_utils import save_json
    from vispose.progress import say

    if args.k < 1:
        raise VisposeError("--k must be at least 1")
    preds = baseline_predictions(args.kind, load_coco(args.train), load_coco(args.gt), args.roi_box, args.k)
    save_json(args.output, preds)
    say(f"wrote {len(preds)} {args.kind} predictions to {args.output}")
    return 0
