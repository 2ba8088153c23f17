"""``uwhandles train``: train one SilhoNet-Fisheye variant on a COCO export (docs/training.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from uwhandles.train import RUN_FOLDER_KIND
from uwhandles.train.presets import config_source
from vispose.cli.framework import add_allow_outside, add_output
from vispose.cli.paths import ROOT, Input, add_input, coco_image_folders, folder_kind

NAME = "train"
HELP = "train a SilhoNet-Fisheye variant (baseline, projective, perspective, each also _direct; perspective_hybrid) on a COCO export"
EXAMPLE = "uwhandles train --variant perspective --train train.json --val val.json --images data/ -o runs/perspective --config paper --config my_small.yaml"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from uwhandles.train.config import VARIANTS  # torch-free

    parser.add_argument("--variant", choices=VARIANTS, help="network variant (default: the config's, else baseline)")
    add_input(parser, ["--train"], type=Path, help="training COCO file (vispose export)")
    add_input(parser, ["--val"], type=Path, help="validation COCO file (best.pt is chosen on it)")
    add_input(
        parser,
        ["--images"],
        kind=ROOT,
        type=Path,
        help="folder the file_name entries of --train are relative to (default: the folder --train records as info.image_root)",
    )
    add_input(
        parser,
        ["--val-images"],
        kind=ROOT,
        type=Path,
        help="image folder of --val (default: the one --val records, else --images)",
    )
    add_output(
        parser,
        required=False,
        type=Path,
        metavar="DIR",
        help="run folder (config.yaml, metrics.jsonl, last.pt, best.pt)",
        legacy=["--out"],
        kind=folder_kind(RUN_FOLDER_KIND, ("metrics.jsonl", "last.pt", "best.pt", "config.yaml")),
    )
    add_input(
        parser,
        ["--config"],
        action="append",
        type=config_source,
        metavar="PRESET|FILE",
        help="a shipped preset (paper, improved, cpu_small, cpu_study) or a YAML file; repeat to stack them,"
        " later ones overriding earlier ones (see --print-config for every key and default)",
    )
    parser.add_argument("--iterations", type=int, help="override the config's iterations")
    parser.add_argument("--device", help="auto | cpu | cuda | cuda:N (overrides the config)")
    add_input(
        parser, ["--init"], type=Path, help="local backbone checkpoint (e.g. a VGG16 state dict); never downloaded"
    )
    parser.add_argument(
        "--restart", action="store_true", help="start from scratch even if the run folder holds last.pt"
    )
    parser.add_argument(
        "--print-config",
        action="store_true",
        help="print the config --config (and --variant, --iterations, --device) resolve to, every key commented, and exit",
    )
    add_allow_outside(
        parser, "an info.image_root or a category's model_file outside its COCO file's folder", "COCO files"
    )


def named_inputs(args: argparse.Namespace) -> list[Input]:
    """The image folders the COCO files' ``file_name`` entries lie in."""
    return coco_image_folders(args.train, args.images) + coco_image_folders(args.val, args.val_images or args.images)


def run(args: argparse.Namespace) -> int:
    from uwhandles.train import require_torch
    from uwhandles.train.config import commented_yaml
    from uwhandles.train.presets import load_configs  # torch-free: a bad config fails before torch loads
    from vispose.errors import VisposeError
    from vispose.progress import say

    overrides: dict[str, object] = {}
    if args.variant:
        overrides["variant"] = args.variant
    if args.iterations is not None:
        overrides["iterations"] = args.iterations
    if args.device:
        overrides["device"] = args.device
    if args.print_config:
        sources = [str(c) for c in args.config or []]
        title = "# uwhandles train: configuration resolved from " + (" + ".join(sources) or "the defaults")
        print(commented_yaml(load_configs(args.config, overrides), title), end="")
        return 0
    missing = [flag for flag, v in (("--train", args.train), ("-o", args.output)) if v is None]
    if missing:
        raise VisposeError(f"missing {', '.join(missing)}", hint=f"example: {EXAMPLE}")
    cfg = load_configs(args.config, overrides)
    from vispose.export.coco import images_dir_for, recorded_image_root_or

    images = images_dir_for(args.images, args.train, allow_outside=args.allow_outside)
    val_images = args.val_images
    if val_images is None and args.val is not None:
        val_images = recorded_image_root_or(args.val, images, allow_outside=args.allow_outside)
    require_torch()
    from uwhandles.train.loop import train

    res = train(
        cfg,
        args.train,
        images,
        args.output,
        val_file=args.val,
        val_images=val_images,
        init=args.init,
        resume=not args.restart,
        allow_outside=args.allow_outside,
    )
    if res.main:  # under torchrun: once, the losses averaged over the processes
        say(
            f"{cfg.variant}: {res.steps} steps, loss {res.first_loss:.4f} -> {res.last_loss:.4f};"
            f" best checkpoint {res.best}"
        )
    return 0
