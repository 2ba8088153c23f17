"""``uwhandles eval``: the paper's pose metrics and tables for one or more prediction files."""

from __future__ import annotations

import argparse
from pathlib import Path

from vispose.cli.framework import add_allow_outside, add_models, add_output
from vispose.cli.paths import add_input, folder_kind

NAME = "eval"
HELP = "evaluate 6D pose predictions against a COCO export (paper Tables I-III: thresholds, ADD-S AUC)"
EXAMPLE = "uwhandles eval --gt test.json --pred perspective=pred_persp.json --pred baseline=pred_base.json -o results/ --latex"


def _method(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if sep and name and path:
        return name, Path(path)
    return Path(text).stem, Path(text)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_input(parser, ["--gt"], required=True, type=Path, help="ground-truth COCO file (vispose export)")
    add_input(
        parser,
        ["--pred"],
        required=True,
        action="append",
        type=_method,
        metavar="[NAME=]FILE",
        help="predictions JSON list (repeat for several methods; NAME defaults to the file stem)",
    )
    add_models(parser, type=Path, help="models.yaml / models.txt for ADD-S points (default: shipped models)")
    add_allow_outside(
        parser,
        "model files outside the --models registry's folder (and OBJ textures outside the OBJ's), "
        "a category's model_file outside the ground truth's folder",
        "registries and COCO files",
    )
    parser.add_argument("--points", type=int, default=1000, help="model surface points for ADD/ADD-S (default 1000)")
    parser.add_argument("--per-category", action="store_true", help="add per-category rows to Tables I and II")
    parser.add_argument(
        "--orientation",
        choices=("apparent", "camera"),
        default="apparent",
        help="frame of Table II: the apparent orientation R_p the network regresses (default; the paper's"
        " numbers read as that) or the recovered camera-frame R; the other is Table II'",
    )
    parser.add_argument("--latex", action="store_true", help="also print (and with -o write) LaTeX tables")
    add_output(
        parser,
        required=False,
        type=Path,
        metavar="DIR",
        help="folder for results.json, tables.md[, tables.tex], curves.png",
        legacy=["--out"],
        kind=folder_kind("evaluation folder", ("results.json", "tables.md")),
    )


def run(args: argparse.Namespace) -> int:
    from uwhandles.metrics import evaluate_methods, load_predictions, model_points, to_json, to_latex, to_markdown
    from uwhandles.metrics.plot import plot_curves
    from vispose.errors import VisposeError
    from vispose.export.coco_read import load_coco
    from vispose.io_utils import atomic_write, save_json
    from vispose.models import load_registry
    from vispose.progress import say

    if args.points < 1:
        raise VisposeError("--points must be at least 1")
    names = [n for n, _ in args.pred]
    if len(set(names)) != len(names):
        raise VisposeError(f"two --pred share a method name ({', '.join(names)})", hint="write NAME=FILE")
    gt = load_coco(args.gt)
    methods = [(name, load_predictions(path, gt)) for name, path in args.pred]
    registry = load_registry(args.models, allow_outside=args.allow_outside) if args.models else None
    points = model_points(gt, registry=registry, n_points=args.points, allow_outside=args.allow_outside)
    missing = [c.name for cid, c in gt.categories.items() if cid not in points]
    if missing:
        say(f"no model for {', '.join(missing)}: ADD/ADD-S reported as n/a (give --models)")
    summaries, errors = evaluate_methods(gt, methods, points, orientation=args.orientation)
    if not any(s["categories"]["ALL"]["n"] for s in summaries.values()):
        say(f"{args.gt}: no annotation to evaluate (all ignored or without a pose); the tables are empty")
    md = to_markdown(summaries, args.per_category)
    print(md)
    tex = to_latex(summaries, args.per_category) if args.latex else None
    if tex:
        print(tex)
    if args.output:
        out: Path = args.output
        save_json(out / "results.json", {"gt": str(args.gt), **to_json(summaries, args.per_category)})
        with atomic_write(out / "tables.md") as f:
            f.write(md)
        if tex:
            with atomic_write(out / "tables.tex") as f:
                f.write(tex)
        plot_curves(errors, gt, out / "curves.png")
        say(f"wrote {out / 'results.json'}, {out / 'tables.md'}, {out / 'curves.png'}")
    return 0
