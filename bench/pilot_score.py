"""Score the GPU pilot's runs (``bench/gpu_pilot.sh`` step b) against the image-free references.

    python3 bench/pilot_score.py DATA OUT

Reads ``OUT/runs/<variant>-s<seed>/predictions.json`` (``uwhandles predict`` on ``DATA/test.json``,
the held-out sequences), adds the box-only and constant references
(:mod:`uwhandles.metrics.baselines`, fitted on ``DATA/train.json``, the box the runs were handed:
``roi_box`` of ``OUT/runs/*/config.yaml``), evaluates everything with :mod:`uwhandles.metrics` and
the ADD-S points of ``DATA/model_points.npz`` (no trimesh needed), and writes ``OUT/pilot.json``
and ``OUT/pilot.md``. Prints one JSON line: per run and per variant (mean over seeds) the median
translation error, its ratio to the box-only and constant references, % under 5 cm and ADD-S AUC.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _row(s: dict[str, Any], box: dict[str, Any], const: dict[str, Any]) -> dict[str, Any]:
    a = s["categories"]["ALL"]
    t = a["translation_median_m"]
    return {
        "n": a["n"],
        "translation_median_cm": None if t is None else round(100 * t, 2),
        "vs_box_only": None if t is None else round(t / box["translation_median_m"], 3),
        "vs_constant": None if t is None else round(t / const["translation_median_m"], 3),
        "translation_5cm_pct": None
        if a["translation_pct"].get("5cm") is None
        else round(a["translation_pct"]["5cm"], 1),
        "adds_auc": None if a["adds_auc"] is None else round(a["adds_auc"], 1),
    }


def score(data: Path, out: Path) -> dict[str, Any]:
    import numpy as np
    import yaml

    from uwhandles.metrics import evaluate_methods, load_predictions, predictions_from_list
    from uwhandles.metrics.baselines import BOX_ONLY, CONSTANT, reference_predictions
    from vispose.export.coco_read import load_coco

    test, train = load_coco(data / "test.json"), load_coco(data / "train.json")
    runs = sorted(p.parent for p in (out / "runs").glob("*/predictions.json"))
    roi_boxes = {yaml.safe_load((r / "config.yaml").read_text())["roi_box"] for r in runs} or {"bbox_amodal"}
    if len(roi_boxes) != 1:
        raise SystemExit(f"the runs were handed different boxes: {sorted(roi_boxes)}")
    methods = [(r.name, load_predictions(r / "predictions.json", test)) for r in runs]
    methods += [
        (name, predictions_from_list(p, test)) for name, p in reference_predictions(train, test, roi_boxes.pop())
    ]
    with np.load(data / "model_points.npz") as z:
        named = {k: z[k] for k in z.files}
    points = {cid: named[c.name] for cid, c in test.categories.items() if c.name in named}
    summaries, _ = evaluate_methods(test, methods, points)
    box, const = summaries[BOX_ONLY]["categories"]["ALL"], summaries[CONSTANT]["categories"]["ALL"]
    rows = {name: _row(s, box, const) for name, s in summaries.items()}
    variants: dict[str, list[dict[str, Any]]] = {}
    for r in runs:
        variants.setdefault(r.name.rsplit("-s", 1)[0], []).append(rows[r.name])
    means = {
        v: {
            k: round(float(np.mean([x[k] for x in xs])), 3)
            for k in ("translation_median_cm", "vs_box_only", "vs_constant")
        }
        | {"seeds": len(xs)}
        for v, xs in variants.items()
        if all(x["translation_median_cm"] is not None for x in xs)
    }
    return {
        "bench": "gpu_pilot_score",
        "test_sequences": sorted({test.sequence_of(i) for i in test.images}),
        "runs": rows,
        "variants": means,
    }


def markdown(result: dict[str, Any]) -> str:
    lines = [
        f"Held-out test sequences: {', '.join(result['test_sequences'])}",
        "",
        "| method | n | translation median (cm) | / box-only | / constant | < 5 cm (%) | ADD-S AUC |",
        "|:---|---:|---:|---:|---:|---:|---:|",
    ]
    for name, r in result["runs"].items():
        cells = [r["n"], r["translation_median_cm"], r["vs_box_only"], r["vs_constant"], r["translation_5cm_pct"]]
        lines.append(
            f"| {name} | " + " | ".join("n/a" if c is None else str(c) for c in cells) + f" | {r['adds_auc']} |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    if len(sys.argv) != 3:
        raise SystemExit("usage: pilot_score.py DATA OUT")
    data, out = Path(sys.argv[1]), Path(sys.argv[2])
    from vispose.io_utils import atomic_write

    result = score(data, out)
    with atomic_write(out / "pilot.json") as f:  # the project's rule: a temporary file, renamed
        f.write(json.dumps(result, indent=1))
    with atomic_write(out / "pilot.md") as f:
        f.write(markdown(result))
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
