"""Does a short training run reproduce? The same run four ways, compared bit for bit.

On a COCO train/val pair (e.g. ``bench/cpu_study.py``'s ``OUT/data``), trains one variant for
``--steps`` steps with ``--config`` four times, each into its own folder under ``-o``:

* ``a``, ``b``: one torch thread, twice (what a rerun of the same command gives);
* ``threads2``: two torch threads (intra-op reductions split another way);
* ``resumed``: one thread, stopped at half the steps and resumed from ``last.pt`` (the data
  order after a resume is reshuffled with a step-dependent seed, see docs/training.md).

Prints ONE JSON line: per way the last loss and the validation figures, and for each way whether
they equal ``a``'s exactly and the largest relative difference of its predictions' translations.

    python3 bench/train_repro.py --data /tmp/cpu_study/data -o /tmp/repro --steps 60
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _one(args: argparse.Namespace, name: str, threads: int, stops: list[int]) -> dict[str, Any]:
    import torch

    from uwhandles.train.loop import train
    from uwhandles.train.predict import predict_file
    from uwhandles.train.presets import load_configs

    torch.set_num_threads(threads)
    run = args.output / name
    data: Path = args.data
    base = {"device": "cpu", "variant": args.variant, "seed": args.seed, "cache_dir": str(args.output / "cache")}
    every = {"val_every": args.steps, "checkpoint_every": max(1, args.steps // 2), "log_every": args.steps}
    result = None
    for stop in stops:
        cfg = load_configs(args.config, {**base, **every, "iterations": stop})
        result = train(cfg, data / "train.json", data / "images", run, val_file=data / "val.json")
    assert result is not None
    preds = predict_file(run / "last.pt", data / "test.json", data / "images", run / "predictions.json", device="cpu")
    return {"last_loss": result.last_loss, "val": result.val, "t": [p["pose"][:3] for p in preds]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True, help="folder with train.json, val.json, test.json, images/")
    ap.add_argument("-o", "--output", type=Path, required=True, help="work folder (removed runs are retrained)")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--variant", default="perspective")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", action="append", help="presets/files (default: improved, cpu_small)")
    args = ap.parse_args()
    args.config = args.config or ["improved", "cpu_small"]

    import numpy as np

    half = max(1, args.steps // 2)
    ways = {
        "a": (1, [args.steps]),
        "b": (1, [args.steps]),
        "threads2": (2, [args.steps]),
        "resumed": (1, [half, args.steps]),
    }
    runs = {name: _one(args, name, threads, stops) for name, (threads, stops) in ways.items()}
    ref = runs["a"]
    out: dict[str, Any] = {"bench": "train_repro", "steps": args.steps, "variant": args.variant, "config": args.config}
    for name, r in runs.items():
        t, t_ref = np.asarray(r["t"]), np.asarray(ref["t"])
        rel = float(np.max(np.abs(t - t_ref) / np.maximum(np.abs(t_ref), 1e-9))) if t.shape == t_ref.shape else None
        out[name] = {
            "last_loss": r["last_loss"],
            "val": r["val"],
            "identical_to_a": r["last_loss"] == ref["last_loss"] and r["val"] == ref["val"] and r["t"] == ref["t"],
            "max_rel_translation_diff": rel,
        }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
