"""Benchmark and accuracy table of the multi-frame refinement (prints one JSON line).

For each seed of ``REFINE_SEEDS`` (tests/refine_fixtures.py) a synthetic sequence (``tiny``
preset at scale 0.5: 1224 x 1024, 40 frames) is generated with its ground truth; every object is
moved 2 cm and turned 5 degrees off its true pose (random directions) and refined over 8 frames
with the camera poses fixed, then refined again from the truth. The table (stderr) lists
start -> end error per object (rotation reduced by the model's symmetry); the JSON line gives the
medians, the worst object, the largest move from the truth and the seconds per object, with
``baseline_s``: the time to read and render the object's 8 frames once in the same run, and
``ratio``: seconds per object over that baseline; ``objects_reverted``: how many the acceptance
test reverted (their end is then their start; the table gives each refine's verdict).

Then (``--yaw-deg``, default 30) every object is turned that far about its up axis through its
footprint (a handle on its plate turned on the spot) and refined again: how many end within 1
degree, how many the acceptance test reverted, and how many were kept though not within 1 degree
or with a worse ADD-S.

Targets (issue 19): median <= 2 mm and <= 0.5 deg, every object better than its start, started
at the truth no move above 0.5 mm, <= 3 s per object. Issue 27: from 2 cm / 5 deg every object
within 1 mm / 0.5 deg; from 30 deg every object within 1 deg or reverted, none kept with a worse
ADD-S.

``--starts N`` refines every object from N different starts (the figures then cover all of
them; the seconds per object only the first).

Usage: ``python3 bench/refine_bench.py [--frames 40] [--seeds 17,23] [--starts 1]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "tests" / "fixtures"))
    from refine_fixtures import REFINE_SEEDS, generate, perturb, truth_project

    from vispose.project.refine import ProjectRefiner, RefineOptions
    from vispose.render import RenderObject

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--seeds", default=",".join(str(s) for s in REFINE_SEEDS))
    ap.add_argument(
        "--yaw-deg",
        type=float,
        default=30.0,
        help="also refine every handle turned this far about its up axis (0: skip)",
    )
    ap.add_argument(
        "--starts",
        type=int,
        default=1,
        help="perturbed starts per object (the first as before; each further one with the others at their truth)",
    )
    args = ap.parse_args(argv)
    rows = []
    yaw_rows: list[dict] = []
    times = []
    truth_moves = []
    baseline = []
    with tempfile.TemporaryDirectory(prefix="refine_bench_") as tmp:
        for seed in (int(s) for s in args.seeds.split(",")):
            seq = generate(Path(tmp), seed, frames=args.frames)
            project, inputs, truth = truth_project(seq)
            rng = np.random.default_rng(seed)
            for oid in truth:
                project.set_world_T_obj(oid, perturb(truth[oid], rng))
            refiner = ProjectRefiner(project, inputs, RefineOptions())
            for oid, T_true in truth.items():
                model = project.instance(oid).model
                start = np.array(project.instance(oid).world_T_obj)
                t0 = time.perf_counter()
                frames = refiner.frames_for(oid)
                for i in frames:  # baseline: read and render each frame once
                    img = inputs.sequence.read(i)
                    mesh = refiner._mesh_data(model)[0]
                    refiner.renderer.set_camera(inputs.camera)
                    refiner.renderer.render_ids(inputs.world_T_cam[i], [RenderObject(mesh, start, oid)])
                    del img
                baseline.append(time.perf_counter() - t0)
                refiner._frames.clear()
                t0 = time.perf_counter()
                res = refiner.refine(oid)
                times.append(time.perf_counter() - t0)
                tail = f"({times[-1]:.2f} s) {res.check}"
                rows.append(_scored(inputs, seed, oid, model, T_true, start, res.world_T_obj, tail, res.kept))
            more = np.random.default_rng(1000 + seed)  # --starts: further starts, the others in place
            for oid, T_true in truth.items():
                project.set_world_T_obj(oid, T_true)
            for _ in range(args.starts - 1):
                for oid, T_true in truth.items():
                    model = project.instance(oid).model
                    refiner.project.set_world_T_obj(oid, perturb(T_true, more))
                    start = np.array(refiner.project.instance(oid).world_T_obj)
                    res = refiner.refine(oid)
                    refiner.project.set_world_T_obj(oid, T_true)
                    tail = f"(another start) {res.check}"
                    rows.append(_scored(inputs, seed, oid, model, T_true, start, res.world_T_obj, tail, res.kept))
            for oid, T_true in truth.items():  # from the truth
                project.set_world_T_obj(oid, T_true)
            for oid, T_true in truth.items():
                res = refiner.refine(oid)
                truth_moves.append(float(np.linalg.norm(res.world_T_obj[:3, 3] - T_true[:3, 3])))
            refiner.close()
            if args.yaw_deg:
                yaw_rows += _yaw_off(seq, seed, args.yaw_deg)
    end_t = [r[4][0] for r in rows]
    end_r = [r[4][1] for r in rows]
    better = sum(1 for r in rows if r[4][0] < r[3][0] and r[4][1] < r[3][1])
    within = sum(1 for r in rows if r[4][0] <= 1e-3 and math.degrees(r[4][1]) <= 0.5)
    out = {
        "bench": "refine",
        "objects": len(rows),
        "median_end_mm": round(1000 * float(np.median(end_t)), 3),
        "median_end_deg": round(math.degrees(float(np.median(end_r))), 3),
        "worst_end_mm": round(1000 * max(end_t), 2),
        "worst_end_deg": round(math.degrees(max(end_r)), 2),
        "objects_better_than_start": better,
        "objects_within_1mm_0.5deg": within,
        "objects_reverted": sum(1 for r in rows if not r[5]),
        "max_move_from_truth_mm": round(1000 * max(truth_moves), 3),
        "seconds_per_object": round(float(np.mean(times)), 3),
        "baseline_s": round(float(np.mean(baseline)), 3),
        "ratio": round(float(np.mean(times)) / max(float(np.mean(baseline)), 1e-9), 2),
    }
    if yaw_rows:
        kept = [r for r in yaw_rows if r["kept"]]
        out |= {
            f"yaw{args.yaw_deg:g}_objects": len(yaw_rows),
            f"yaw{args.yaw_deg:g}_within_1deg": sum(1 for r in yaw_rows if r["end_deg"] <= 1.0),
            f"yaw{args.yaw_deg:g}_reverted": len(yaw_rows) - len(kept),
            f"yaw{args.yaw_deg:g}_kept_not_within_1deg": sum(1 for r in kept if r["end_deg"] > 1.0),
            f"yaw{args.yaw_deg:g}_kept_adds_worse": sum(
                1 for r in kept if r["adds_after"] >= r["adds_before"] and r["moved"]
            ),
            f"yaw{args.yaw_deg:g}_worst_kept_deg": round(max((r["end_deg"] for r in kept), default=0.0), 2),
        }
    print(json.dumps(out))
    return 0


def _scored(inputs, seed: int, oid: int, model: str, T_true, start, end, tail: str, kept: bool) -> tuple:
    """One refine's row (seed, object, model, start error, end error, kept), printed to stderr."""
    from refine_fixtures import pose_error

    e0, e1 = pose_error(inputs, model, T_true, start), pose_error(inputs, model, T_true, end)
    print(
        f"seed {seed} #{oid} {model:12s} {1000 * e0[0]:5.1f} mm {math.degrees(e0[1]):5.2f} deg -> "
        f"{1000 * e1[0]:6.2f} mm {math.degrees(e1[1]):6.2f} deg  {tail}",
        file=sys.stderr,
    )
    return (seed, oid, model, e0, e1, kept)


def _yaw_off(seq: Path, seed: int, deg: float) -> list[dict]:
    """Each object of ``seq`` turned ``deg`` about its up axis (alternating sign) and refined,
    with the tag map beside the camera poses as tag SLAM writes it; per object its end error,
    whether the refine kept its result, and ADD-S before and after."""
    from place_fixtures import tag_map_project, turned_about_up
    from refine_fixtures import adds_m, pose_error

    from vispose.project.refine import ProjectRefiner, RefineOptions

    project, inputs, objects, _ = tag_map_project(seq, with_objects=True)
    truth = {oid: T for oid, (_, T) in objects.items()}
    out = []
    for k, (oid, T_true) in enumerate(truth.items()):
        model = project.instance(oid).model
        project.set_world_T_obj(oid, turned_about_up(inputs, model, T_true, deg if k % 2 == 0 else -deg))
    refiner = ProjectRefiner(project, inputs, RefineOptions())
    try:
        for oid, T_true in truth.items():
            model = project.instance(oid).model
            start = np.array(project.instance(oid).world_T_obj)
            res = refiner.refine(oid)
            adds = adds_m(inputs, model, T_true, start, res.world_T_obj)
            e0, e1 = pose_error(inputs, model, T_true, start), pose_error(inputs, model, T_true, res.world_T_obj)
            kept = getattr(res, "kept", True)  # the code before the acceptance test kept everything
            moved = bool(res.moved_m or res.turned_rad)
            out.append(
                {
                    "end_deg": math.degrees(e1[1]),
                    "kept": kept,
                    "adds_before": adds[0],
                    "adds_after": adds[1],
                    "moved": moved,
                }
            )
            print(
                f"yaw seed {seed} #{oid} {model:12s} {math.degrees(e0[1]):5.1f} deg -> {1000 * e1[0]:6.2f} mm "
                f"{math.degrees(e1[1]):6.2f} deg, ADD-S {1000 * adds[0]:.1f} -> {1000 * adds[1]:.1f} mm; "
                f"{getattr(res, 'check', '') or ('moved' if moved else 'unchanged')}",
                file=sys.stderr,
            )
    finally:
        refiner.close()
    return out


if __name__ == "__main__":
    sys.exit(main())
