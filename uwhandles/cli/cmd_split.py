"""``uwhandles split``: train/val/test files from one COCO export, by sequence."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.framework import add_allow_outside, add_output
from vispose.cli.paths import add_input, folder_kind

NAME = "split"
HELP = "split a COCO export by sequence into train/val/test files (ids kept)"
EXAMPLE = "uwhandles split all.json --by sequence --train s01 s02 s03 --val s04 --test s05,s06 -o splits/"


def _names(values: list[str] | None) -> list[str]:
    return [n for v in values or [] for n in v.split(",") if n]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["coco"], type=Path, help="COCO export (e.g. from uwhandles merge)")
    parser.add_argument("--by", choices=["sequence"], default="sequence", help="what to split by (sequence)")
    for split in ("train", "val", "test"):
        parser.add_argument(
            f"--{split}", nargs="+", metavar="SEQ", help=f"sequence names for {split} (space or comma separated)"
        )
    add_output(
        parser,
        type=Path,
        metavar="DIR",
        help="folder for train.json, val.json, test.json",
        legacy=["--out"],
        kind=folder_kind("split folder", ("train.json", "val.json", "test.json")),
    )
    add_allow_outside(parser, "an info.image_root outside its COCO file's folder", "COCO files")


def run(args: argparse.Namespace) -> int:
    from uwhandles.dataset.merge import sequences_of, split_by_sequence
    from vispose.errors import VisposeError
    from vispose.export.coco import image_root_note
    from vispose.export.coco_read import load_coco
    from vispose.io_utils import save_json
    from vispose.progress import say

    splits = {s: _names(getattr(args, s)) for s in ("train", "val", "test") if getattr(args, s)}
    if not splits:
        raise VisposeError("no split given", hint="name sequences with --train/--val/--test")
    ds = load_coco(args.coco, require_poses=False)
    parts = split_by_sequence(ds, splits, args.output, allow_outside=args.allow_outside)
    for name, data in parts.items():
        save_json(args.output / f"{name}.json", data)
        note = image_root_note(args.output / f"{name}.json", data["info"])
        if note:
            say(note)
        say(
            f"{name}: {len(data['images'])} images, {len(data['annotations'])} annotations -> {args.output / f'{name}.json'}"
        )
    unused = [s for s in sequences_of(ds) if not any(s in v for v in splits.values())]
    if unused:
        say(f"not in any split: {', '.join(unused)}")
    return 0
