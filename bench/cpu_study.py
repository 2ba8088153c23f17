"""The reduced study a CPU can finish: both presets, all seven variants, three seeds each.

Data: whole synthetic sequences (``uwhandles.synth``, preset ``tiny``: 612 x 512, the real lens
scaled by 0.25, with its occluders: mount panels, bars and boulders hide the handles, visible
fractions 0-1), exported with the generator's visible masks and split by whole sequences
(``bench/pilot_prepare.py``'s ``make_split_data``: the last two sequences are the test split,
scenes never trained on; the one before them validation, which alone picks ``best.pt``). Then,
for each preset (``paper``, ``improved``, each stacked with ``cpu_small``'s sizes) and each seed,
``uwhandles study`` on them (``OUT/study/<preset>/seed<k>/``), and one report of all runs
(``OUT/report-<presets>.md``, ``OUT/summary-<presets>.json``): per preset, each variant's median errors and ADD-S AUC
as mean +- sd over the seeds beside the image-free references (box-only, box-kNN ``R_p``,
constant: deterministic, so one value), and the cost in core-minutes (CPU time of this process
and its children).

Prints ONE JSON line: the same numbers.

    nice python3 bench/cpu_study.py -o /tmp/cpu_study                       # 2 presets x 7 variants x 3 seeds
    python3 bench/cpu_study.py -o D --data-only; python3 bench/cpu_study.py -o D --presets paper &
    python3 bench/cpu_study.py -o D --presets improved; wait; python3 bench/cpu_study.py -o D  # both, one report
    python3 bench/cpu_study.py -o D --presets improved --seeds 1 --iterations 20   # a smoke run

What such a budget can show: whether each variant's pipeline learns from the images, i.e. gets
below the image-free references on scenes it never saw, and how far the seeds spread. What it
cannot: how the variants rank at the paper's scale (its data, image size and 400,000 steps).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

#: what the tables report, from each method's pooled (ALL) summary: (key, label, scale, format)
FIGURES = (
    ("translation_median_m", "translation median (cm)", 100.0, ".2f"),
    ("rotation_apparent_median_deg", "R_p median (°)", 1.0, ".1f"),
    ("rotation_camera_median_deg", "R median (°)", 1.0, ".1f"),
    ("adds_auc", "ADD-S AUC", 1.0, ".1f"),
)


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def mean_sd(values: list[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for one value)."""
    import numpy as np

    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def aggregate(results: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``{method: {figure key: [value per seed]}}`` from the seeds' ``results.json`` contents."""
    out: dict[str, dict[str, Any]] = {}
    for res in results:
        for name, summary in res["methods"].items():
            a = summary["categories"]["ALL"]
            per = out.setdefault(name, {k: [] for k, *_ in FIGURES})
            for k, *_ in FIGURES:
                if a.get(k) is not None:
                    per[k].append(float(a[k]))
    return out


def table_lines(preset: str, agg: dict[str, dict[str, Any]], references: tuple[str, ...]) -> list[str]:
    """One markdown table: mean +- sd over the seeds (one value for the references)."""
    lines = [
        f"**{preset}** (mean ± sd over the seeds; references are image-free and deterministic)",
        "",
        "| Method | seeds | " + " | ".join(label for _, label, *_ in FIGURES) + " |",
        "|:---|---:|" + "---:|" * len(FIGURES),
    ]
    for name, per in agg.items():
        cells = []
        for k, _, scale, fmt in FIGURES:
            vals = per[k]
            if not vals:
                cells.append("n/a")
                continue
            m, sd = mean_sd([v * scale for v in vals])
            cells.append(format(m, fmt) if name in references else f"{m:{fmt}} ± {sd:{fmt}}")
        n = len(per[FIGURES[0][0]])
        lines.append(f"| {name} | {'-' if name in references else n} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, required=True, help="work folder (data/, study/, report.md)")
    ap.add_argument("--sequences", type=int, default=8, help="whole sequences (default 8: 5 train, 1 val, 2 test)")
    ap.add_argument("--frames", type=int, default=30, help="frames per sequence (default 30)")
    ap.add_argument("--iterations", type=int, default=400, help="steps per run (default 400)")
    ap.add_argument("--seeds", type=int, default=3, help="training seeds per variant (default 3)")
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first..first+seeds-1 (default 0)")
    ap.add_argument("--downsample", type=float, help="image downsampling (default cpu_small's 8)")
    ap.add_argument("--presets", default="paper,improved", help="comma-separated (default paper,improved)")
    ap.add_argument("--variants", help="comma-separated subset (default: all seven)")
    ap.add_argument("--data-only", action="store_true", help="make OUT/data and stop (then run presets in parallel)")
    ap.add_argument("--threads", type=int, default=int(os.environ.get("OMP_NUM_THREADS", "1")))
    args = ap.parse_args()

    import torch
    from pilot_prepare import make_split_data

    from uwhandles.metrics.baselines import BOX_ONLY, CONSTANT
    from uwhandles.train.study import parse_variants, run_study
    from vispose.io_utils import atomic_write

    torch.set_num_threads(args.threads)
    t0, cpu0 = time.perf_counter(), _cpu_seconds()
    data_dir = args.output / "data"
    files = {s: data_dir / f"{s}.json" for s in ("train", "val", "test")}
    if not all(p.is_file() for p in files.values()):
        files = make_split_data(data_dir, args.sequences, args.frames, seed=11, quality=90)
    t_data = time.perf_counter() - t0
    if args.data_only:
        print(json.dumps({"bench": "cpu_study", "data": str(data_dir), "seconds": round(t_data, 1)}))
        return 0
    variants = parse_variants(args.variants)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    every = max(1, args.iterations // 3)
    out: dict[str, Any] = {"bench": "cpu_study", "threads": args.threads, "iterations": args.iterations}
    report = [
        "# Reduced study (bench/cpu_study.py)",
        "",
        f"{args.sequences} whole tiny synthetic sequences of {args.frames} frames with occluders: "
        f"{args.sequences - 3} train, 1 validation (picks `best.pt`), 2 test (scenes never trained on). "
        f"{args.iterations} steps per run, seeds {seeds[0]}-{seeds[-1]}, sizes of `cpu_small`"
        + ("." if args.downsample is None else f", downsample {args.downsample:g}."),
        "",
    ]
    runs_s: dict[str, float] = {}
    for preset in [p.strip() for p in args.presets.split(",") if p.strip()]:
        results = []
        for seed in seeds:
            t1 = time.perf_counter()
            overrides = {
                "device": "cpu",
                "seed": seed,
                "iterations": args.iterations,
                "val_every": every,
                "checkpoint_every": every,
                "log_every": every,
                **({} if args.downsample is None else {"downsample": args.downsample}),
            }
            results.append(
                run_study(
                    files["train"],
                    files["test"],
                    data_dir / "images",
                    args.output / "study" / preset / f"seed{seed}",
                    config=[preset, "cpu_small"],
                    overrides=overrides,
                    val_file=files["val"],
                    variants=variants,
                )
            )
            runs_s[f"{preset}/seed{seed}"] = round(time.perf_counter() - t1, 1)
        agg = aggregate(results)
        report += table_lines(preset, agg, (BOX_ONLY, CONSTANT))
        out[preset] = {name: {k: [round(v, 4) for v in per[k]] for k, *_ in FIGURES} for name, per in agg.items()}
    core_min = (_cpu_seconds() - cpu0) / 60.0
    wall_min = (time.perf_counter() - t0) / 60.0
    report += [f"Cost: {core_min:.1f} core-minutes of CPU time ({wall_min:.1f} min wall, data {t_data:.0f} s)."]
    out.update(core_minutes=round(core_min, 1), wall_minutes=round(wall_min, 1), seconds_per_study=runs_s)
    tag = args.presets.replace(",", "+") + ("" if args.first_seed == 0 else f"-from{args.first_seed}")
    with atomic_write(args.output / f"report-{tag}.md") as f:  # a temporary file, renamed
        f.write("\n".join(report) + "\n")
    with atomic_write(args.output / f"summary-{tag}.json") as f:
        f.write(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
