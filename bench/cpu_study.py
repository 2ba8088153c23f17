"""The reduced six-variant study a CPU can finish in under an hour, end to end.

Generates tiny synthetic sequences (``uwhandles.synth``, preset ``tiny``: 612 x 512, the real lens
scaled by 0.25), exports each (``vispose export``) as training frames (0-29), validation frames
(30-33) and held-out test frames (36-41: later viewpoints of the same scenes, never trained on),
merges them, and runs ``uwhandles study --config improved --config cpu_study`` on them. The
report (``OUT/study/report.md``) has the paper's tables plus a constant predictor and a
"learning check": every variant's median translation and orientation errors on the test frames
as a fraction of the constant predictor's.

Prints ONE JSON line: per variant steps/s, seconds, and the two ratios; the constant predictor's
medians; the wall time, and the full study's estimated minutes at the measured rates
(``--full-iterations``, default that of the cpu_study preset).

    python3 bench/cpu_study.py -o /tmp/cpu_study                   # the reduced study (~45 min of one idle core)
    python3 bench/cpu_study.py -o D --threads 1 --variants baseline,projective_direct,perspective_direct &
    python3 bench/cpu_study.py -o D --threads 1 --variants projective,perspective,baseline_direct; wait
    python3 bench/cpu_study.py -o D                                # the same on two cores, then the report of all six
    python3 bench/cpu_study.py -o /tmp/cpu_study --iterations 300  # a short version, to extrapolate

What such a budget can show: that each variant's pipeline (framing, targets, both stages,
recovery of R from R_p, evaluation) learns from the images (errors well below the constant
predictor's on frames it never saw). What it cannot: how the variants rank (the paper's
question), which needs the paper's data, image scale and 400,000 steps.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TRAIN_FRAMES = range(0, 30)
VAL_FRAMES = range(30, 34)
TEST_FRAMES = range(36, 42)


def make_data(root: Path, sequences: int, seed: int) -> dict[str, Path]:
    """Synthetic sequences exported as merged train/val/test COCO files under ``root``."""
    from uwhandles.dataset.merge import merge_coco
    from uwhandles.synth import generate
    from vispose.export import export_coco
    from vispose.export.coco_read import load_coco
    from vispose.io_utils import save_json

    parts: dict[str, list[Any]] = {"train": [], "val": [], "test": []}
    for k in range(sequences):
        seq = root / f"seq{k + 1:02d}"
        synth = generate(seq, preset="tiny", frames=TEST_FRAMES.stop, seed=seed + k, quiet=True)
        project = synth.ground_truth_project()
        for split, frames in (("train", TRAIN_FRAMES), ("val", VAL_FRAMES), ("test", TEST_FRAMES)):
            path = seq / f"{split}.json"
            if not path.is_file():
                export_coco(project, path, frames=list(frames))
            parts[split].append(load_coco(path))
    out = {}
    for split, datasets in parts.items():
        path = root / f"{split}.json"
        save_json(path, merge_coco(datasets, path).data)
        out[split] = path
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, required=True, help="work folder (data/ and study/)")
    ap.add_argument("--sequences", type=int, default=12, help="synthetic sequences (default 12)")
    ap.add_argument("--iterations", type=int, help="steps per variant (default: the cpu_study preset's)")
    ap.add_argument("--full-iterations", type=int, help="steps per variant of the study to extrapolate to")
    ap.add_argument("--variants", help="comma-separated subset (default: all six)")
    ap.add_argument("--config", action="append", help="presets/files (default: improved, cpu_study)")
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "2")))
    args = ap.parse_args()

    import torch

    from uwhandles.train.config import PAPER_VARIANTS
    from uwhandles.train.presets import load_configs
    from uwhandles.train.study import parse_variants, run_study
    from vispose.export.coco import recorded_image_root

    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    data = make_data(args.output / "data", args.sequences, seed=11)
    t_data = time.perf_counter() - t0
    sources = args.config or ["improved", "cpu_study"]
    overrides: dict[str, Any] = {"device": "cpu"}
    if args.iterations:
        overrides["iterations"] = args.iterations
    variants = parse_variants(args.variants or ",".join(PAPER_VARIANTS))  # perspective_hybrid only when named
    study_dir = args.output / "study"
    results = run_study(
        data["train"],
        data["test"],
        recorded_image_root(data["train"]),
        study_dir,
        config=sources,
        overrides=overrides,
        val_file=data["val"],
        test_images=recorded_image_root(data["test"]),
        variants=variants,
    )
    full = args.full_iterations or load_configs(sources).iterations
    runs = json.loads((study_dir / "study.json").read_text())["variants"]
    methods = results["methods"]
    const = methods["Constant"]["categories"]["ALL"]
    box = methods["Box-only"]["categories"]["ALL"]  # the image-free references (no pixel read)
    out: dict[str, Any] = {"bench": "cpu_study", "threads": args.threads, "config": sources, "variants": {}}
    total_s = 0.0
    for v, r in runs.items():
        summary = json.loads((Path(r["run_dir"]) / "summary.json").read_text())
        steps, secs = int(summary["steps"]), float(summary["seconds"])
        a = methods[r["name"]]["categories"]["ALL"]
        out["variants"][v] = {
            "steps": steps,
            "train_seconds": secs,
            "steps_per_s": round(steps / secs, 3) if secs else None,
            "translation_median_cm": round(100 * a["translation_median_m"], 2),
            "translation_vs_constant": round(a["translation_median_m"] / const["translation_median_m"], 3),
            "translation_vs_box_only": round(a["translation_median_m"] / box["translation_median_m"], 3),
            "orientation_Rp_median_deg": round(a["rotation_apparent_median_deg"], 2),
            "orientation_vs_constant": round(
                a["rotation_apparent_median_deg"] / const["rotation_apparent_median_deg"], 3
            ),
            "orientation_vs_box_only": round(
                a["rotation_apparent_median_deg"] / box["rotation_apparent_median_deg"], 3
            ),
            "adds_auc": a["adds_auc"],
        }
        total_s += full * secs / max(steps, 1)
    out["constant"] = {
        "translation_median_cm": round(100 * const["translation_median_m"], 2),
        "orientation_Rp_median_deg": round(const["rotation_apparent_median_deg"], 2),
        "adds_auc": const["adds_auc"],
    }
    out["box_only"] = {
        "translation_median_cm": round(100 * box["translation_median_m"], 2),
        "orientation_Rp_median_deg": round(box["rotation_apparent_median_deg"], 2),
        "adds_auc": box["adds_auc"],
    }
    out["test_instances"] = const["n"]
    out["data_seconds"] = round(t_data, 1)
    out["wall_seconds"] = round(time.perf_counter() - t0, 1)
    out["full_iterations"] = full
    out["full_study_training_minutes_estimate"] = round(total_s / 60.0, 1)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
