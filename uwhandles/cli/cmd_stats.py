"""``uwhandles stats``: per-sequence and per-category statistics of COCO exports, with plots."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.paths import add_input, declare, folder_kind, json_format_kind

NAME = "stats"
HELP = "dataset statistics per sequence and category (counts, visibility, distance, off-axis angle, boxes, viewpoints)"
EXAMPLE = "uwhandles stats train.json val.json --plots stats_plots/ --json stats.json"

#: ``format`` of the statistics JSON (how ``--json FILE`` tells its own file from any other)
STATS_FORMAT = "uwhandles stats"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["coco"], nargs="+", type=Path, help="COCO export(s) (several are pooled)")
    plots = parser.add_argument(
        "--plots", type=Path, metavar="DIR", help="write histograms.png, fov_polar.png, viewpoints.png"
    )
    declare(parser, plots, output=folder_kind("folder of statistics plots", ("histograms.png", "fov_polar.png")))
    as_json = parser.add_argument(
        "--json", nargs="?", const="-", metavar="FILE", help="write the statistics as JSON to FILE (no FILE: to stdout)"
    )
    declare(
        parser, as_json, output=json_format_kind("statistics file written by uwhandles stats", "format", STATS_FORMAT)
    )


def run(args: argparse.Namespace) -> int:
    import json

    from uwhandles.dataset import load_many
    from uwhandles.dataset.stats import annotation_table, check_countable, dataset_stats, stats_markdown
    from uwhandles.dataset.stats_plots import write_plots
    from vispose.io_utils import save_json
    from vispose.progress import say

    ds = load_many(args.coco, require_poses=False)
    check_countable(ds)
    tab = annotation_table(ds)
    stats = dataset_stats(ds, tab)
    if args.json == "-":
        print(json.dumps({"format": STATS_FORMAT, **stats}, indent=1))
    else:
        print(stats_markdown(stats))
        if args.json:
            save_json(args.json, {"format": STATS_FORMAT, **stats})
    if args.plots:
        limits = list(stats["camera_max_angle_deg"].values())
        paths = write_plots(tab, args.plots, max(limits) if limits else None)
        say("wrote " + ", ".join(str(p) for p in paths))
    return 0
