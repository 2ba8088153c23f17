"""Benchmark of adding handles at a click, headless (prints one JSON line).

For each seed of ``PLACE_SEEDS`` (tests/fixtures/place_fixtures.py) a synthetic sequence (``tiny``
preset at scale 0.5, ``--frames`` frames) is generated with its true camera poses and tag map
and an empty project. For each handle, a person's click is simulated: a pixel of its footprint
(its base on the mount plate, with up to 1.5 px of jitter) in a frame where it is large and in
view. Then, with nothing in between, exactly what a user runs:

    vispose project place P --model NAME --click IMAGE,U,V
    vispose project refine P --object ID

(in this process, through ``vispose.cli.main``). The error to the truth (rotation reduced by the
model's symmetry) is measured after each. The baseline, in the same run on the same clicks, is
the same two commands with ``place --no-search`` (the pose Add at click gave before the
orientation search: upright, facing the camera); refine itself still tries the turns about the
plate's normal there, so the baseline shows what the search adds on top of refine's own.

Target (issue 27): at least 9 of 10 placements within 3 mm and 1 degree after the refine.

Usage: ``python3 bench/place_bench.py [--frames 24] [--seeds 41,43,47,53] [--no-baseline]``
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _cli(*argv: str) -> str:
    from vispose.cli import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        rc = main(list(argv))
    if rc != 0:
        raise SystemExit(f"vispose {' '.join(argv)} exited {rc}")
    return out.getvalue()


def place_and_refine(path: Path, name: str, model: str, uv: np.ndarray, search: bool) -> tuple[int, str, str]:
    """``place --model --click`` then ``refine --object``; the new id and both outputs."""
    click = f"{name},{uv[0]:.2f},{uv[1]:.2f}"
    placed = _cli(
        "project", "place", str(path), "--model", model, "--click", click, *([] if search else ["--no-search"])
    )
    m = re.search(r"added #(\d+)", placed)
    assert m, placed
    oid = int(m.group(1))
    refined = _cli("project", "refine", str(path), "--object", str(oid), "--quiet")
    return oid, placed, refined


def run_seed(tmp: Path, seed: int, frames: int, search: bool, rows: list[dict]) -> None:
    from place_fixtures import base_click, tag_map_project
    from refine_fixtures import generate, pose_error

    from vispose.project import load_project

    seq = generate(tmp, seed, frames=frames)
    _, inputs, truth, path = tag_map_project(seq)
    rng = np.random.default_rng(seed)
    for true_id, (model, T_true) in truth.items():
        frame, uv = base_click(inputs, model, T_true, rng)
        t0 = time.perf_counter()
        oid, placed, refined = place_and_refine(path, inputs.sequence.frames[frame], model, uv, search)
        seconds = time.perf_counter() - t0
        T_end = load_project(path, verify="skip").instance(oid).world_T_obj
        e = pose_error(inputs, model, T_true, T_end)
        rows.append(
            {
                "seed": seed,
                "object": true_id,
                "model": model,
                "end_mm": 1000 * e[0],
                "end_deg": math.degrees(e[1]),
                "kept": "reverted" not in refined,
                "seconds": seconds,
            }
        )
        print(
            f"{'search' if search else 'no search'} seed {seed} #{true_id} {model:12s} -> {1000 * e[0]:6.2f} mm "
            f"{math.degrees(e[1]):6.2f} deg ({seconds:.1f} s)\n    {placed.splitlines()[1].strip()}\n"
            f"    {refined.splitlines()[1].strip()}",
            file=sys.stderr,
        )


def summary(rows: list[dict]) -> dict:
    good = sum(1 for r in rows if r["end_mm"] <= 3.0 and r["end_deg"] <= 1.0)
    return {
        "placements": len(rows),
        "within_3mm_1deg": good,
        "median_end_mm": round(float(np.median([r["end_mm"] for r in rows])), 2),
        "median_end_deg": round(float(np.median([r["end_deg"] for r in rows])), 2),
        "worst_end_mm": round(max(r["end_mm"] for r in rows), 1),
        "worst_end_deg": round(max(r["end_deg"] for r in rows), 1),
        "refines_reverted": sum(1 for r in rows if not r["kept"]),
        "seconds_per_placement": round(float(np.mean([r["seconds"] for r in rows])), 1),
    }


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "tests" / "fixtures"))
    from place_fixtures import PLACE_SEEDS

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--seeds", default=",".join(str(s) for s in PLACE_SEEDS))
    ap.add_argument("--no-baseline", action="store_true", help="skip the run without the orientation search")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    out: dict = {"bench": "place"}
    for search in (True, False) if not args.no_baseline else (True,):
        rows: list[dict] = []
        with tempfile.TemporaryDirectory(prefix="place_bench_") as tmp:
            for seed in seeds:
                run_seed(Path(tmp), seed, args.frames, search, rows)
        out["search" if search else "baseline_no_search"] = summary(rows)
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
