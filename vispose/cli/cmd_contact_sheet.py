"""``vispose contact-sheet``: a PNG grid of exported frames with model outlines and boxes."""

from __future__ import annotations

import argparse

from vispose.cli.framework import add_allow_outside, add_models, add_output, number
from vispose.cli.paths import IMAGE, ROOT, Input, add_input, coco_image_folders, parsed_json, registry_meshes

NAME = "contact-sheet"
HELP = "draw every N-th exported frame with its model outlines (through the fisheye model) and boxes into one PNG"
EXAMPLE = "vispose contact-sheet annotations.json --images seq/images -o sheet.png --every 20"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["annotations"], metavar="annotations.json", help="COCO file written by vispose export")
    add_input(
        parser,
        ["--images"],
        kind=ROOT,
        metavar="DIR",
        help="folder holding the images' file_name (default: the folder the file records as info.image_root)",
    )
    add_output(parser, metavar="sheet.png", help="PNG to write", kind=IMAGE)
    parser.add_argument(
        "--every",
        type=number("--every", integer=True, min=1),
        metavar="N",
        help="take every N-th image (default: about 12 frames spread over the export)",
    )
    parser.add_argument(
        "--tile-width",
        type=number("--tile-width", integer=True, min=32, max=4096),
        metavar="PX",
        help="width of each frame on the sheet (default 640)",
    )
    parser.add_argument(
        "--columns",
        type=number("--columns", integer=True, min=1, max=64),
        metavar="N",
        help="frames per row (default 3)",
    )
    parser.add_argument(
        "--allow-missing", action="store_true", help="draw missing images as grey tiles instead of stopping"
    )
    add_models(parser, help="models registry to find the models by name (default: each category's model_file)")
    add_allow_outside(
        parser, "an info.image_root, model_file or registry model file outside its file's folder", "files"
    )


def named_inputs(args: argparse.Namespace) -> list[Input]:
    """The image folders the COCO file's ``file_name`` entries lie in, and the meshes it draws:
    the categories' ``model_file`` (relative to the COCO file) or the ``--models`` entries (an
    OBJ's materials and textures follow from them, :func:`vispose.cli.paths.obj_inputs`)."""
    from pathlib import Path

    found = coco_image_folders(args.annotations, args.images) + registry_meshes(args.models)
    data = parsed_json(Path(args.annotations), limit=512 << 20)
    cats = data.get("categories") if isinstance(data, dict) else None
    for c in cats if isinstance(cats, list) else []:
        mf = c.get("model_file") if isinstance(c, dict) else None
        if isinstance(mf, str) and mf and "\x00" not in mf:
            found.append(Input(f"the model_file of category {c.get('name')!r}", Path(args.annotations).parent / mf))
    return found


def run(args: argparse.Namespace) -> int:
    from vispose.export.contact_sheet import contact_sheet
    from vispose.progress import say

    n = contact_sheet(
        args.annotations,
        args.images,
        args.output,
        every=args.every,
        **({"tile_width": args.tile_width} if args.tile_width is not None else {}),
        **({"columns": args.columns} if args.columns is not None else {}),
        models=args.models,
        allow_missing=args.allow_missing,
        allow_outside=args.allow_outside,
    )
    say(f"wrote {args.output} ({n} frames)")
    return 0
