"""Prepare, on a CPU, everything ``bench/gpu_pilot.sh`` needs on a bare, offline GPU machine.

The GPU machines this project can use have no moderngl, trimesh, rtree or zlib-ng, so nothing can
be rendered or synthesised there. This writes, under ``OUT`` (default ``pilot_data/``, ignored by
git: carry it to the machine with the run, never commit it):

* ``images/seqNN/*.jpg``: whole synthetic sequences (``uwhandles synth --preset tiny``: 612 x 512,
  the real lens scaled by 0.25) as JPEG, a few MB in all;
* ``train.json``, ``val.json``, ``test.json``: COCO files split by whole sequences (the test
  sequences are scenes never trained on), categories on the shipped models;
* ``cache/``: per pilot configuration, the render cache ``uwhandles train`` reads (the meshes'
  arrays, reference views, silhouette targets and stage-2 bank, validation points), so training
  there renders nothing (``uwhandles.train.loop.render_caches``);
* ``model_points.npz``: the ADD-S surface points per category, for scoring there;
* ``pilot.yaml``: the configuration the pilot trains with, ``prepare.json``: what was made.

    python3 bench/pilot_prepare.py                 # the GPU pilot's data (paper preset at 612 x 512)
    python3 bench/pilot_prepare.py --dry-run -o D  # the CPU dry run's (cpu_small sizes, fewer frames)
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: the two variants of the paper's main translation finding, without the ROI's size and position
PILOT_VARIANTS = ("perspective", "perspective_direct")
#: what the GPU pilot trains with, on top of ``--config paper``: the tiny preset's 612 x 512 images
#: at full resolution (the paper's /2-/3 of 2448 x 2048 are 816-1224 wide), from scratch (the
#: machine is offline: no ImageNet weights), validation and checkpoints as a short run needs
GPU_CONFIG: dict[str, Any] = {
    "downsample": 1.0,
    "num_workers": 4,
    "cache_images": True,
    "log_every": 50,
    "val_every": 250,
    "checkpoint_every": 250,
    "max_val_samples": 200,
    "model": {"roi_geometry": False},
}
#: the dry run's: cpu_small sizes (stacked after paper), a few steps
DRY_CONFIG: dict[str, Any] = {"log_every": 2, "val_every": 4, "checkpoint_every": 4, "model": {"roi_geometry": False}}


def _sequence(work: Path, k: int, frames: int, seed: int) -> Any:
    """One synthetic sequence exported as a COCO dataset (every frame)."""
    from uwhandles.synth import generate
    from vispose.export.coco_read import load_coco

    seq = work / f"seq{k + 1:02d}"
    generate(seq, preset="tiny", frames=frames, seed=seed + k, quiet=True).export_coco(
        seq / "all.json", frames=list(range(frames))
    )
    return load_coco(seq / "all.json")


def _as_jpeg(ds: Any, out: Path, quality: int) -> dict[str, Any]:
    """``ds`` as a COCO dict whose images are JPEGs under ``out/images`` (``image_root: images``),
    categories on the shipped models (no ``model_file``: the same meshes on every machine)."""
    import cv2

    from vispose.export.coco import recorded_image_root
    from vispose.export.coco_read import dataset_to_dict

    data = dataset_to_dict(ds)
    root = recorded_image_root(ds.path)
    for img in data["images"]:
        name = f"{img.get('sequence') or 'seq'}/{Path(img['file_name']).stem}.jpg"
        dst = out / "images" / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        image = cv2.imread(str(root / img["file_name"]), cv2.IMREAD_COLOR)
        if image is None or not cv2.imwrite(str(dst), image, [cv2.IMWRITE_JPEG_QUALITY, quality]):
            raise RuntimeError(f"cannot convert {root / img['file_name']} to {dst}")
        img["file_name"] = name
    for cat in data["categories"]:
        cat.pop("model_file", None)
        cat.pop("model_units", None)
    data["info"] = {**data.get("info", {}), "image_root": "images"}
    return data


def make_split_data(out: Path, sequences: int, frames: int, seed: int, quality: int) -> dict[str, Path]:
    """``sequences`` whole sequences: the last two the test split, the one before it validation."""
    from uwhandles.dataset.merge import merge_coco
    from vispose.export.coco_read import dataset_from_dict
    from vispose.io_utils import save_json

    if sequences < 4:
        raise SystemExit("--sequences must be at least 4 (train, val, two test)")
    split_of = ["train"] * (sequences - 3) + ["val"] + ["test"] * 2
    parts: dict[str, list[Any]] = {"train": [], "val": [], "test": []}
    made: dict[str, list[str]] = {"train": [], "val": [], "test": []}  # what each split was made from
    with tempfile.TemporaryDirectory(prefix="pilot-synth-") as tmp:
        for k in range(sequences):
            data = _as_jpeg(_sequence(Path(tmp), k, frames, seed), out, quality)
            # read as if it lay at the output (its image_root "images" is relative to it) ...
            parts[split_of[k]].append(dataset_from_dict(data, out / f"{split_of[k]}.json"))
            made[split_of[k]].append(
                f"uwhandles synth --preset tiny --frames {frames} --seed {seed + k} (seq{k + 1:02d})"
            )
    files = {}
    for split, datasets in parts.items():
        path = out / f"{split}.json"
        merged = merge_coco(datasets, path).data
        merged["info"]["sources"] = made[split]  # ... but its sources are the sequences, not that output
        save_json(path, merged)
        files[split] = path
    return files


def write_caches(out: Path, files: dict[str, Path], sources: list[str]) -> None:
    """The render cache of every pilot variant's configuration, and the ADD-S points."""
    import numpy as np

    from uwhandles.metrics import model_points
    from uwhandles.train.loop import render_caches
    from uwhandles.train.presets import load_configs
    from vispose.export.coco_read import load_coco

    for v in PILOT_VARIANTS:
        cfg = load_configs(sources, {"variant": v, "cache_dir": str(out / "cache"), "device": "cpu"})
        render_caches(cfg, files["train"], out / "images", val_file=files["val"])
    test = load_coco(files["test"])
    points = model_points(test)
    arrays: dict[str, Any] = {test.categories[cid].name: p for cid, p in points.items()}
    np.savez_compressed(out / "model_points.npz", **arrays)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", type=Path, default=ROOT / "pilot_data", help="folder (default pilot_data/)")
    ap.add_argument("--dry-run", action="store_true", help="the CPU dry run's data (cpu_small sizes, 8 frames)")
    ap.add_argument("--sequences", type=int, default=6, help="whole sequences (default 6: 3 train, 1 val, 2 test)")
    ap.add_argument("--frames", type=int, help="frames per sequence (default 16; --dry-run 6)")
    ap.add_argument("--seed", type=int, default=101, help="first sequence's seed (default 101)")
    ap.add_argument("--quality", type=int, default=85, help="JPEG quality (default 85)")
    args = ap.parse_args()

    import yaml

    from vispose.io_utils import save_json

    t0 = time.perf_counter()
    out: Path = args.output
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    frames = args.frames or (6 if args.dry_run else 16)
    overrides = DRY_CONFIG if args.dry_run else GPU_CONFIG
    (out / "pilot.yaml").write_text(yaml.safe_dump(overrides), encoding="utf-8")
    sources = ["paper", "cpu_small", str(out / "pilot.yaml")] if args.dry_run else ["paper", str(out / "pilot.yaml")]
    files = make_split_data(out, args.sequences, frames, args.seed, args.quality)
    write_caches(out, files, sources)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    facts = {
        "bench": "pilot_prepare",
        "dry_run": args.dry_run,
        "config": [s if s != str(out / "pilot.yaml") else "pilot.yaml" for s in sources],
        "sequences": args.sequences,
        "frames": frames,
        "images": len(list((out / "images").rglob("*.jpg"))),
        "megabytes": round(size / 1e6, 2),
        "seconds": round(time.perf_counter() - t0, 1),
    }
    save_json(out / "prepare.json", facts)
    print(json.dumps(facts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
