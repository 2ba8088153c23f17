"""``uwhandles study``: the paper's comparison, end to end.

Trains each variant with one configuration (``DIR/<variant>/``), predicts poses for the test
file's annotated ROIs, evaluates every prediction set with :mod:`uwhandles.metrics` and writes one
combined report with the paper's three tables (translation and orientation accuracy under
thresholds, ADD-S AUC per handle type), six rows / columns as in Tables I-III:

* ``DIR/report.md`` (markdown tables + run facts), ``DIR/tables.tex`` (the tables in LaTeX as
  ``uwhandles eval --latex`` writes them, a rule between the silhouette and ``_direct`` groups),
  ``DIR/results.json`` (the tables' numbers), ``DIR/study.json`` (per variant: steps, training
  time, losses, checkpoint, predictions file).

Every table also has the image-free references (:mod:`uwhandles.metrics.baselines`), which never
look at a pixel: a ``Box-only`` row (the ray through the ROI box's centre at a distance fitted to
the box's size per category on the training set, and the ``R_p`` of the nearest training boxes)
and a ``Constant`` row (the constant predictor of :mod:`uwhandles.metrics.constant`: the training
set's mean translation and medoid apparent orientation per category). The report's "learning
check" gives each variant's median errors as a fraction of both: what a variant learnt from the
images is what takes it below the box-only figure, not only below the constant's.

A variant whose ``best.pt`` already exists after the configured iterations is not retrained
(``train`` resumes an unfinished one), so an interrupted study continues where it stopped.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from uwhandles.metrics.baselines import BOX_ONLY, CONSTANT, DEFAULT_K
from uwhandles.train.checkpoint import load_checkpoint
from uwhandles.train.config import VARIANTS
from uwhandles.train.loop import train
from uwhandles.train.predict import predict_file
from uwhandles.train.presets import load_configs
from vispose.errors import VisposeError
from vispose.io_utils import atomic_write, load_json, save_json
from vispose.progress import say

#: The paper's names of the variants (Tables I-III).
DISPLAY_NAMES = {
    "baseline": "Baseline",
    "projective": "Projective",
    "perspective": "Perspective",
    "baseline_direct": "Baseline-Direct",
    "projective_direct": "Projective-Direct",
    "perspective_direct": "Perspective-Direct",
    "perspective_hybrid": "Perspective-Hybrid",
}


def parse_variants(text: str | None) -> tuple[str, ...]:
    """``"baseline,perspective"`` -> the variants in the paper's order; None -> all seven."""
    if not text:
        return VARIANTS
    names = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in names if v not in VARIANTS]
    if bad:
        raise VisposeError(f"unknown variant {bad[0]!r}", key="--variants", hint=f"use some of {', '.join(VARIANTS)}")
    return tuple(v for v in VARIANTS if v in names)


def _finished(run: Path, iterations: int) -> bool:
    best = run / "best.pt"
    last = run / "last.pt"
    if not (best.is_file() and last.is_file()):
        return False
    try:
        return int(load_checkpoint(last)["step"]) >= iterations
    except VisposeError:
        return False


def _best_step(run: Path, summary: dict[str, Any]) -> int:
    """The step ``best.pt`` holds: from ``summary.json`` (runs before it recorded it: read off
    the checkpoint)."""
    if summary.get("best_step") is not None:
        return int(summary["best_step"])
    return int(load_checkpoint(run / "best.pt")["step"])


def _learning_rows(summaries: dict[str, Any]) -> list[str]:
    """Markdown rows: each method's median errors and their ratios to the box-only and the
    constant predictors'."""
    const = summaries.get(CONSTANT, {}).get("categories", {}).get("ALL", {})
    box = summaries.get(BOX_ONLY, {}).get("categories", {}).get("ALL", {})

    def cell(v: float | None, ref: float | None, scale: float, fmt: str) -> tuple[str, str]:
        if v is None:
            return "n/a", "n/a"
        ratio = "n/a" if not ref else f"{v / ref:.2f}"
        return format(v * scale, fmt), ratio

    lines = [
        "**Learning check: median errors on the test frames, and as a fraction of the image-free"
        " box-only and constant predictors'**",
        "",
        "| Method | translation (cm) | / box-only | / constant | orientation R_p (°) | / box-only | / constant"
        " | orientation R (°) | ADD-S AUC |",
        "|:---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name, s in summaries.items():
        a = s["categories"]["ALL"]
        tr = cell(a["translation_median_m"], const.get("translation_median_m"), 100.0, ".2f")
        trb = cell(a["translation_median_m"], box.get("translation_median_m"), 100.0, ".2f")[1]
        ro = cell(a["rotation_apparent_median_deg"], const.get("rotation_apparent_median_deg"), 1.0, ".1f")
        rob = cell(a["rotation_apparent_median_deg"], box.get("rotation_apparent_median_deg"), 1.0, ".1f")[1]
        rc = "n/a" if a["rotation_camera_median_deg"] is None else f"{a['rotation_camera_median_deg']:.1f}"
        auc = "n/a" if a["adds_auc"] is None else f"{a['adds_auc']:.2f}"
        lines.append(f"| {name} | {tr[0]} | {trb} | {tr[1]} | {ro[0]} | {rob} | {ro[1]} | {rc} | {auc} |")
    return [*lines, ""]


def groups_of(variants: Sequence[str]) -> list[list[str]]:
    """The display names in the paper's two groups, silhouette variants then ``_direct`` ones, and
    a third for ``_hybrid`` (the paper's proposed method, Sec. VI)."""
    sil = [DISPLAY_NAMES[v] for v in variants if not v.endswith(("_direct", "_hybrid"))]
    direct = [DISPLAY_NAMES[v] for v in variants if v.endswith("_direct")]
    hybrid = [DISPLAY_NAMES[v] for v in variants if v.endswith("_hybrid")]
    return [g for g in (sil, direct, hybrid) if g]


def _report_lines(
    train_file: str | Path, test_file: str | Path, names: list[str], summaries: dict[str, Any], runs: dict[str, Any]
) -> list[str]:
    """``report.md``: the result tables, the learning check, then steps, training time and losses per variant."""
    from uwhandles.metrics import to_markdown

    lines = [
        "# SilhoNet-Fisheye study",
        "",
        f"Training file: `{train_file}`; test file: `{test_file}`; configuration: "
        f"`{' + '.join(names) if names else 'defaults'}`. Image-free references (no pixel read): `{BOX_ONLY}` (the"
        " ray through the ROI box's centre at a distance fitted to the box's angular size per category on the"
        f" training set, the R_p of the {DEFAULT_K} nearest training boxes); "
        f"`{CONSTANT}` (the training set's mean translation and medoid apparent orientation per category).",
        "",
        to_markdown(summaries),
        *_learning_rows(summaries),
        "`best.pt` (the checkpoint every table uses) is the validation pass with the best `best.pt by`"
        " figure (the final model without a validation file).",
        "",
        "A rerun gives the same numbers only with the same torch threads and without a resume"
        " (another thread count splits the CPU reductions another way; a resume reshuffles the data).",
        "",
        "| Variant | Steps | `best.pt` step | `best.pt` by | Training time (s) | First loss | Last loss"
        " | Threads | Resumed at |",
        "|:---|---:|---:|:---|---:|---:|---:|---:|---:|",
    ]
    for r in runs.values():
        fl = "n/a" if r["first_loss"] is None else f"{r['first_loss']:.3f}"
        ll = "n/a" if r["last_loss"] is None else f"{r['last_loss']:.3f}"
        row = f"| {r['name']} | {r['steps']} | {r['best_step']} | {r['best_metric']} | {r['train_seconds']:.1f}"
        thr = "n/a" if r.get("torch_threads") is None else str(r["torch_threads"])
        res = "n/a" if r.get("resumed_at") is None else str(r["resumed_at"])
        lines.append(f"{row} | {fl} | {ll} | {thr} | {res} |")
    return lines


def _references(train_file: str | Path, gt: Any, roi_box: str, out: Path) -> list[tuple[str, Any]]:
    """The image-free references' predictions for ``gt`` (written to ``out``), as ``(name, Predictions)``."""
    from uwhandles.metrics import predictions_from_list
    from uwhandles.metrics.baselines import reference_predictions
    from vispose.export.coco_read import load_coco

    files = {BOX_ONLY: out / "box_predictions.json", CONSTANT: out / "constant_predictions.json"}
    methods = []
    for name, preds in reference_predictions(load_coco(train_file), gt, roi_box):
        path = files[name]
        save_json(path, preds)
        methods.append((name, predictions_from_list(preds, gt, path)))
    return methods


def _write_study(
    out: Path,
    train_file: str | Path,
    test_file: str | Path,
    names: list[str],
    overrides: dict[str, Any] | None,
    variants: Sequence[str],
    summaries: dict[str, Any],
    runs: dict[str, Any],
) -> dict[str, Any]:
    """Write the study's ``tables.tex``, ``results.json``, ``study.json`` and ``report.md``
    (``names``: its ``--config`` sources); returns the ``results.json`` content."""
    from uwhandles.metrics import to_json, to_latex

    with atomic_write(out / "tables.tex") as f:
        f.write(to_latex(summaries, groups=groups_of(variants)))
    results = {"train": str(train_file), "test": str(test_file), **to_json(summaries)}
    save_json(out / "results.json", results)
    save_json(out / "study.json", {"variants": runs, "config": names, "overrides": overrides or {}})
    with atomic_write(out / "report.md") as f:
        f.write("\n".join(_report_lines(train_file, test_file, names, summaries, runs)) + "\n")
    say(f"wrote {out / 'report.md'}, {out / 'tables.tex'} and {out / 'results.json'}")
    return results


def run_study(
    train_file: str | Path,
    test_file: str | Path,
    images_dir: str | Path,
    out_dir: str | Path,
    *,
    config: Sequence[str | Path] | str | Path | None = None,
    overrides: dict[str, Any] | None = None,
    val_file: str | Path | None = None,
    test_images: str | Path | None = None,
    variants: Sequence[str] = VARIANTS,
    models: str | Path | None = None,
    init: str | Path | None = None,
    orientation: str = "apparent",
    allow_outside: bool = False,
) -> dict[str, Any]:
    """Train, predict and evaluate ``variants``; returns the ``results.json`` content.

    ``config``: ``--config`` sources (preset names or files, later overriding earlier).
    """
    from uwhandles.metrics import evaluate_methods, model_points, predictions_from_list
    from vispose.export.coco_read import load_coco
    from vispose.models import load_registry

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    gt = load_coco(test_file)  # fail early on a bad test file
    sources = [config] if isinstance(config, str | Path) else list(config or [])
    runs: dict[str, Any] = {}
    methods = []
    for v in variants:
        cfg = load_configs(sources, {**(overrides or {}), "variant": v})
        if cfg.cache_dir is None:  # one render cache for every variant (its keys differ where renders do)
            cfg = load_configs(sources, {**(overrides or {}), "variant": v, "cache_dir": str(out / "cache")})
        run = out / v
        t0 = time.perf_counter()
        if _finished(run, cfg.iterations):
            say(f"{v}: already trained ({run / 'best.pt'})")
            trained = False
        else:
            say(f"{v}: training {cfg.iterations} steps into {run}")
            train(cfg, train_file, images_dir, run, val_file=val_file, init=init, allow_outside=allow_outside)
            trained = True
        train_s = time.perf_counter() - t0
        pred_path = run / "predictions.json"
        t1 = time.perf_counter()
        preds = predict_file(run / "best.pt", test_file, test_images or images_dir, pred_path, device=cfg.device)
        summary_path = run / "summary.json"
        summary = load_json(summary_path, "run summary") if summary_path.is_file() else {}
        runs[v] = {
            "name": DISPLAY_NAMES[v],
            "run_dir": str(run),
            "trained_now": trained,
            "train_seconds": round(train_s, 2),
            "predict_seconds": round(time.perf_counter() - t1, 2),
            "steps": summary.get("steps"),
            "best_step": _best_step(run, summary),
            "best_metric": cfg.best_metric if val_file is not None else "final model (no --val)",
            "first_loss": summary.get("first_loss"),
            "last_loss": summary.get("last_loss"),
            "torch_threads": summary.get("torch_threads"),
            "resumed_at": summary.get("resumed_at"),
            "predictions": str(pred_path),
            "n_predictions": len(preds),
        }
        methods.append((DISPLAY_NAMES[v], predictions_from_list(preds, gt, pred_path)))
    roi_box = load_configs(sources, overrides or {}).roi_box  # the box the networks are handed
    methods.extend(_references(train_file, gt, roi_box, out))
    registry = load_registry(models) if models is not None else None
    points = model_points(gt, registry=registry, allow_outside=allow_outside)
    summaries, _ = evaluate_methods(gt, methods, points, orientation=orientation)
    return _write_study(out, train_file, test_file, [str(c) for c in sources], overrides, variants, summaries, runs)


__all__ = ["BOX_ONLY", "CONSTANT", "DISPLAY_NAMES", "groups_of", "parse_variants", "run_study"]
