"""``uwhandles study``: train, predict and evaluate the seven SilhoNet-Fisheye variants (the paper's six and perspective_hybrid); one combined report."""

from __future__ import annotations

import argparse
from pathlib import Path

from uwhandles.train.presets import config_source
from vispose.cli.framework import add_allow_outside, add_models, add_output
from vispose.cli.paths import ROOT, Input, add_input, coco_image_folders, folder_kind

NAME = "study"
HELP = "the paper's study (six variants, and perspective_hybrid): train each variant with one config, predict the test set, write the three tables"
EXAMPLE = "uwhandles study --train train.json --val val.json --test test.json --images data/ -o study/ --config paper"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["--train"], required=True, type=Path, help="training COCO file")
    add_input(parser, ["--test"], required=True, type=Path, help="test COCO file (ground-truth ROIs are the input)")
    add_input(
        parser,
        ["--images"],
        kind=ROOT,
        type=Path,
        help="image folder of --train (default: the folder --train records as info.image_root)",
    )
    add_input(
        parser,
        ["--test-images"],
        kind=ROOT,
        type=Path,
        help="image folder of --test (default: the one --test records, else --images)",
    )
    add_input(parser, ["--val"], type=Path, help="validation COCO file (chooses each variant's best.pt)")
    add_output(
        parser,
        type=Path,
        metavar="DIR",
        help="study folder: one run folder per variant, report.md, results.json",
        legacy=["--out"],
        kind=folder_kind("study folder", ("report.md", "results.json")),
    )
    add_input(
        parser,
        ["--config"],
        action="append",
        type=config_source,
        metavar="PRESET|FILE",
        help="preset (paper, improved, cpu_small, cpu_study) or YAML file shared by every variant; repeat to"
        " stack, later overriding earlier (the 'variant' key is ignored)",
    )
    parser.add_argument(
        "--orientation",
        choices=("apparent", "camera"),
        default="apparent",
        help="frame of Table II (as uwhandles eval): apparent R_p (default) or the recovered R",
    )
    parser.add_argument("--variants", help="comma-separated subset (default: all seven)")
    parser.add_argument("--iterations", type=int, help="override the config's iterations")
    parser.add_argument("--device", help="auto | cpu | cuda | cuda:N")
    add_models(parser, type=Path, help="models.yaml for ADD-S points (default: the shipped models)")
    add_input(parser, ["--init"], type=Path, help="local backbone checkpoint for every variant")
    add_allow_outside(
        parser, "an info.image_root or a category's model_file outside its COCO file's folder", "COCO files"
    )


def named_inputs(args: argparse.Namespace) -> list[Input]:
    """The image folders the COCO files' ``file_name`` entries lie in."""
    found = coco_image_folders(args.train, args.images) + coco_image_folders(args.test, args.test_images)
    return found + coco_image_folders(args.val, args.images)


def run(args: argparse.Namespace) -> int:
    from uwhandles.train import require_torch

    require_torch()
    from uwhandles.train.study import parse_variants, run_study
    from vispose.export.coco import images_dir_for, recorded_image_root_or

    variants = parse_variants(args.variants)
    images = images_dir_for(args.images, args.train, allow_outside=args.allow_outside)
    test_images = args.test_images
    if test_images is None:
        test_images = recorded_image_root_or(args.test, images, allow_outside=args.allow_outside)

    overrides: dict[str, object] = {}
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.device:
        overrides["device"] = args.device
    run_study(
        args.train,
        args.test,
        images,
        args.output,
        config=args.config,
        overrides=overrides,
        val_file=args.val,
        test_images=test_images,
        variants=variants,
        models=args.models,
        init=args.init,
        orientation=args.orientation,
        allow_outside=args.allow_outside,
    )
    print((args.output / "report.md").read_text(encoding="utf-8"))
    return 0
