"""``uwhandles crops``: a virtual perspective image per annotation, centred on the object."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.framework import add_allow_outside, add_output, add_workers, number, workers
from vispose.cli.paths import ROOT, Input, add_input, coco_image_folders, folder_kind, json_key

NAME = "crops"
HELP = "virtual perspective crops centred on each annotated object (the paper's 'perspective' input) + their COCO file"
EXAMPLE = "uwhandles crops annotations.json --images dataset/ -o crops/ --size 400 --focal 350 --workers 2"


def _holds_crop_set(folder: Path) -> bool:
    """A crop set of an earlier release (before the marker): its ``crops.json`` in our format."""
    from uwhandles.dataset.crop_set import DESCRIPTION

    info = json_key(folder / "crops.json", "info")
    return isinstance(info, dict) and info.get("description") == DESCRIPTION


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["coco"], type=Path, help="COCO export with poses")
    add_input(
        parser,
        ["--images"],
        kind=ROOT,
        type=Path,
        help="folder the images' file_name are relative to (default: the folder the file records as info.image_root)",
    )
    add_output(
        parser,
        type=Path,
        metavar="DIR",
        help="output folder (images/ and crops.json)",
        legacy=["--out"],
        kind=folder_kind("crop set", ("crops.json",), _holds_crop_set),
    )
    parser.add_argument(
        "--size",
        type=number("--size", integer=True, min=8, max=4096),
        default=400,
        help="crop width = height in pixels, 8..4096 (default 400)",
    )
    parser.add_argument(
        "--focal",
        type=number("--focal", positive=True, max=1e6),
        default=350.0,
        help="virtual focal length in pixels (default 350)",
    )
    parser.add_argument("--ext", default=".png", choices=[".png", ".jpg"], help="crop image type (default .png)")
    parser.add_argument("--skip-ignored", action="store_true", help="no crops for annotations marked ignore")
    add_workers(parser, "processes cropping images in parallel")
    add_allow_outside(
        parser, "file_name entries outside --images, an info.image_root outside the file's folder", "annotation files"
    )


def named_inputs(args: argparse.Namespace) -> list[Input]:
    """The image folders the COCO file's ``file_name`` entries lie in."""
    return coco_image_folders(args.coco, args.images)


def run(args: argparse.Namespace) -> int:
    from uwhandles.dataset.crop_set import write_crop_set
    from uwhandles.dataset.crops import CropOptions
    from vispose.errors import VisposeError
    from vispose.export.coco_read import load_coco
    from vispose.progress import say

    n_workers = workers(args)
    from vispose.export.coco import images_dir_for

    ds = load_coco(args.coco)
    images = images_dir_for(args.images, args.coco, ds.info, allow_outside=args.allow_outside)
    if not images.is_dir():
        raise VisposeError(
            "image folder not found", path=images, hint="pass --images DIR" if args.images is None else None
        )
    opts = CropOptions(
        size=args.size,
        focal=args.focal,
        ext=args.ext,
        include_ignored=not args.skip_ignored,
        allow_outside=args.allow_outside,
    )
    data = write_crop_set(ds, images, args.output, opts, workers=n_workers)
    skipped = data["info"]["skipped_images"]
    say(f"wrote {len(data['images'])} crops and {args.output / 'crops.json'}")
    if skipped:
        say(f"skipped {len(skipped)} images:")
        for s in skipped:
            say(f"  {s['file_name']}: {s['reason']}")
    return 0
