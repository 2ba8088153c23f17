"""``uwhandles merge``: several COCO exports into one (unique ids, shared categories)."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.framework import add_allow_outside, add_output
from vispose.cli.paths import COCO, add_input

NAME = "merge"
HELP = "merge COCO exports into one file (new unique ids, categories shared by name, sequence names kept, file_name relative to a common image root)"
EXAMPLE = "uwhandles merge seq01/annotations.json seq02/annotations.json -o all.json"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["coco"], nargs="+", type=Path, help="COCO exports to merge")
    add_output(parser, type=Path, metavar="FILE", help="merged COCO file", kind=COCO)
    parser.add_argument(
        "--rename",
        action="store_true",
        help="a sequence whose name an earlier file already uses becomes NAME_2 (NAME_3, ...) instead of an error",
    )
    add_allow_outside(parser, "an info.image_root outside its COCO file's folder", "COCO files")


def run(args: argparse.Namespace) -> int:
    from uwhandles.dataset.merge import merge_coco
    from vispose.export.coco import image_root_note
    from vispose.export.coco_read import load_coco
    from vispose.io_utils import save_json
    from vispose.progress import say

    datasets = [load_coco(p, require_poses=False) for p in args.coco]
    result = merge_coco(datasets, args.output, rename=args.rename, allow_outside=args.allow_outside)
    merged = result.data
    save_json(args.output, merged)
    for note in [*result.notes, image_root_note(args.output, merged["info"])]:
        if note:
            say(note)
    seqs = sorted({img["sequence"] for img in merged["images"]})
    say(
        f"wrote {args.output}: {len(merged['images'])} images, {len(merged['annotations'])} annotations, "
        f"{len(merged['categories'])} categories, {len(seqs)} sequences; images under {merged['info']['image_root']}"
    )
    return 0
