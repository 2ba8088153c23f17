"""Training throughput, FLOPs and peak memory of the seven SilhoNet-Fisheye variants at the paper's image scales.

Each variant runs real training steps (stage 1 forward/backward/Adam, plus the stage-2 step for
the silhouette variants; with ``stage2.schedule: separate``, the paper preset's, its steps are
counted at their own number and batch size) of the configured preset (``--config``, default ``paper``) on synthetic
batches shaped like the paper's: 2448x2048 fisheye images downsampled by 3 (baseline,
projective) or by 2 (perspective), 2 or 3 (image, ROI) pairs per batch, each pair from its own
image (what random sampling gives). Data loading and rendering are not timed. ``--flops`` counts
the FLOPs of one training step instead (``torch.utils.flop_counter`` on the meta device: no
computation, so the paper's full networks can be counted on any machine) and converts them to
GPU hours at ``--gpu-tflops`` sustained (default 100, about a third of an H100's dense TF32 peak).

Prints ONE JSON line: per variant steps/s and seconds/step (median over the timed steps; the mean
too), peak memory (CUDA: max allocated; CPU:
peak RSS of this process since a per-variant reset through /proc/self/clear_refs, with the RSS at
the reset, which includes what earlier variants left mapped), the ratio of
each variant's steps/s to the baseline's measured in the same run, and the hours a 400,000-step
six-variant study (356,000 for perspective_direct, as in the paper) would take at these rates.

    python3 bench/train_bench.py                      # CPU, the paper preset (slow: a few steps)
    python3 bench/train_bench.py --device cuda --steps 20
    python3 bench/train_bench.py --width 16 --steps 2 # quick look on a laptop
    python3 bench/train_bench.py --flops              # FLOPs per step and estimated GPU hours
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

import numpy as np
import torch

from uwhandles.synth.presets import UWHANDLES_CAMERA
from uwhandles.train.config import VARIANTS, config_from_dict
from uwhandles.train.data import net_camera
from uwhandles.train.losses import rotation_loss, symmetry_tables
from uwhandles.train.predict import build_networks
from uwhandles.train.presets import merged_dict
from uwhandles.train.roi import frame_kind, roi_frames, roi_geometry
from uwhandles.train.sampling import camera_params
from uwhandles.train.step import stage1_losses
from vispose.models import Symmetry

PAPER_STEPS = {v: 400_000 for v in VARIANTS} | {"perspective_direct": 356_000}  # perspective_hybrid: not in the paper


def _rss_peak_mb() -> float:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _reset_rss_peak() -> bool:
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def synthetic_batch(
    cfg: Any, rois_per_image: int, rng: np.random.Generator, device: torch.device
) -> dict[str, torch.Tensor]:
    """A batch like :class:`uwhandles.train.batches.Collate` makes, with random images and ROIs."""
    cam = net_camera(UWHANDLES_CAMERA, cfg.effective_downsample)
    n_roi = cfg.effective_batch_size  # (image, ROI) pairs
    n_img = max(1, n_roi // max(rois_per_image, 1))  # pairs sharing an image share its backbone pass
    roi_image = np.arange(n_roi) % n_img
    size = rng.uniform(0.04, 0.12, size=(n_roi, 2)) * cam.width
    centre = np.stack([rng.uniform(0.25, 0.75, n_roi) * cam.width, rng.uniform(0.25, 0.75, n_roi) * cam.height], axis=1)
    boxes = np.concatenate([centre - size / 2, centre + size / 2], axis=1)
    fr = roi_frames(boxes, cam)
    s = cfg.model.silhouette_size
    q = rng.normal(size=(n_roi, 4))
    batch = {
        "images": torch.from_numpy(rng.integers(0, 255, size=(n_img, 3, cam.height, cam.width), dtype=np.uint8)),
        "roi_image": torch.from_numpy(roi_image.astype(np.int64)),
        "boxes": torch.from_numpy(fr.boxes),
        "theta0": torch.from_numpy(fr.theta0),
        "phi0": torch.from_numpy(fr.phi0),
        "half_tan": torch.from_numpy(fr.half_tan),
        "camera": camera_params(cam)[None].expand(n_roi, -1).contiguous(),
        "geometry": torch.from_numpy(roi_geometry(frame_kind(cfg.base_variant), fr, cam)).float(),
        "class_index": torch.from_numpy(rng.integers(0, 3, n_roi)),
        "offset": torch.from_numpy(rng.uniform(-0.2, 0.2, (n_roi, 2))).float(),
        "distance": torch.from_numpy(rng.uniform(0.5, 2.0, n_roi)).float(),
        "q_apparent": torch.from_numpy(q / np.linalg.norm(q, axis=1, keepdims=True)).float(),
        "silhouette": torch.from_numpy((rng.uniform(size=(n_roi, 1, s, s)) > 0.5).astype(np.float32)),
    }
    out = {k: v.to(device) for k, v in batch.items()}
    out["images"] = out["images"].float().div_(255.0).sub_(0.5)
    return out


def stage2_steps(cfg: Any, variant: str) -> int:
    """Stage-2 steps of a paper-length run: one per stage-1 step, or its own count when separate."""
    return cfg.effective_stage2_iterations if cfg.stage2.schedule == "separate" else PAPER_STEPS[variant]


def bench_config(variant: str, args: argparse.Namespace) -> Any:
    overrides: dict[str, Any] = {"variant": variant}
    if args.width:
        overrides["model"] = {"width": args.width, "fuse_channels": max(16, 4 * args.width)}
    return config_from_dict(merged_dict(args.config or ["paper"], overrides))


class SavedBytes:
    """Bytes autograd saves for the backward pass while active (``saved_tensors_hooks``; works on
    the meta device). Tensors saved twice, or views of one storage, count each time: an upper
    bound of the activation memory of a step."""

    def __init__(self) -> None:
        self.total = 0

    def hooks(self) -> Any:
        def pack(t: torch.Tensor) -> torch.Tensor:
            self.total += t.numel() * t.element_size()
            return t

        return torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t)


def flops_variant(variant: str, args: argparse.Namespace) -> dict[str, Any]:
    """FLOPs of one training step (both stages, forward and backward) on the meta device, the
    bytes stage 1 saves for backward, and its parameters (Adam holds 4 copies: weights, gradients,
    two moments)."""
    from torch.utils.flop_counter import FlopCounterMode

    cfg = bench_config(variant, args)
    meta = torch.device("meta")
    rng = np.random.default_rng(0)
    refs = torch.zeros(3, cfg.references.planes, cfg.references.size, cfg.references.size, dtype=torch.uint8)
    model, stage2 = build_networks(cfg, 3, refs, 1.0)
    model.to(meta).train()
    batch = {k: v.to(meta) for k, v in synthetic_batch(cfg, args.rois_per_image, rng, torch.device("cpu")).items()}
    tables = symmetry_tables([Symmetry()] * 3).to(meta)
    saved = SavedBytes()
    with FlopCounterMode(display=False) as fc:
        with saved.hooks():
            parts = stage1_losses(cfg, model(batch), batch, tables)
        parts["total"].backward()
    stage1 = fc.get_total_flops()
    params = sum(p.numel() for p in model.parameters())
    stage2_flops = 0
    if stage2 is not None:
        stage2.to(meta).train()
        s = cfg.model.silhouette_size
        b = cfg.stage2.batch_size
        sil = torch.zeros(b, 1, s, s, device=meta)
        c = torch.zeros(b, dtype=torch.long, device=meta)
        with FlopCounterMode(display=False) as fc2:
            stage2(sil, c).sum().backward()
        stage2_flops = fc2.get_total_flops()
    total = stage1 + stage2_flops
    run_flops = PAPER_STEPS[variant] * stage1 + stage2_steps(cfg, variant) * stage2_flops
    hours = run_flops / (args.gpu_tflops * 1e12) / 3600.0
    return {
        "tflop_per_step": round(total / 1e12, 3),
        "stage2_tflop": round(stage2_flops / 1e12, 3),
        "batch": cfg.effective_batch_size,
        "gpu_hours_at_sustained": round(hours, 2),
        "stage1_params_m": round(params / 1e6, 1),
        "stage1_saved_gb": round(saved.total / 2**30, 2),
        "stage1_memory_bound_gb": round((saved.total + 16 * params) / 2**30, 2),
    }


def bench_variant(variant: str, args: argparse.Namespace, device: torch.device) -> dict[str, Any]:
    cfg = bench_config(variant, args)
    rng = np.random.default_rng(0)
    refs = torch.from_numpy(
        rng.integers(0, 255, (3, cfg.references.planes, cfg.references.size, cfg.references.size), dtype=np.uint8)
    )
    model, stage2 = build_networks(cfg, 3, refs, 1.0)
    model.to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    opt2 = None
    if stage2 is not None:
        stage2.to(device).train()
        opt2 = torch.optim.Adam(stage2.parameters(), lr=cfg.stage2.lr)
    tables = symmetry_tables([Symmetry()] * 3).to(device)
    batch = synthetic_batch(cfg, args.rois_per_image, rng, device)
    s = cfg.model.silhouette_size
    bank = torch.rand(cfg.stage2.batch_size, 1, s, s, device=device)
    bank_q = torch.nn.functional.normalize(torch.randn(cfg.stage2.batch_size, 4, device=device), dim=1)
    bank_c = torch.zeros(cfg.stage2.batch_size, dtype=torch.long, device=device)

    def step() -> None:
        parts = stage1_losses(cfg, model(batch), batch, tables)
        opt.zero_grad(set_to_none=True)
        parts["total"].backward()
        opt.step()
        if stage2 is not None and opt2 is not None:
            loss2 = rotation_loss(stage2(bank, bank_c), bank_q, bank_c, tables, cfg.loss.rotation_eps).mean()
            opt2.zero_grad(set_to_none=True)
            loss2.backward()
            opt2.step()

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    if device.type == "cuda":
        torch.cuda.empty_cache()
        torch.cuda.reset_peak_memory_stats(device)
    rss_reset = _reset_rss_peak()
    rss0 = _rss_peak_mb()
    for _ in range(args.warmup):
        step()
    sync()
    times = []
    for _ in range(args.steps):
        t0 = time.perf_counter()
        step()
        sync()
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))  # the median resists other processes' bursts on a shared machine
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated(device) / 2**20
        peak_kind = "cuda_max_allocated"
    else:  # peak resident set since the reset (includes what earlier variants left mapped)
        peak = _rss_peak_mb()
        peak_kind = "rss_peak" if rss_reset else "rss_peak_process"
    cam = net_camera(UWHANDLES_CAMERA, cfg.effective_downsample)
    n_params = sum(p.numel() for p in model.parameters()) + (
        sum(p.numel() for p in stage2.parameters()) if stage2 else 0
    )
    return {
        "steps_per_s": round(1.0 / dt, 4),
        "s_per_step": round(dt, 4),
        "s_per_step_mean": round(float(np.mean(times)), 4),
        "peak_mem_mb": round(peak, 1),
        "peak_mem_kind": peak_kind,
        "rss_at_start_mb": round(rss0, 1) if device.type != "cuda" else None,
        "input": f"{cam.width}x{cam.height}",
        "downsample": cfg.effective_downsample,
        "batch": cfg.effective_batch_size,
        "rois": int(batch["roi_image"].shape[0]),
        "params_m": round(n_params / 1e6, 2),
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N")
    p.add_argument(
        "--variants",
        default=",".join(VARIANTS),
        help="comma-separated (baseline is always measured: the ratio's reference)",
    )
    p.add_argument("--steps", type=int, default=2, help="timed steps per variant (default 2)")
    p.add_argument("--warmup", type=int, default=1, help="untimed steps first (default 1)")
    p.add_argument("--config", action="append", help="presets / files, stacked (default: paper)")
    p.add_argument("--width", type=int, default=0, help="first VGG block channels (default: the config's)")
    p.add_argument("--rois-per-image", type=int, default=1, help="pairs of a batch sharing an image (default 1)")
    p.add_argument("--flops", action="store_true", help="count FLOPs per step (meta device) instead of timing")
    p.add_argument("--gpu-tflops", type=float, default=100.0, help="sustained TFLOP/s for --flops' GPU hours")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    args = p.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("train_bench: no CUDA device", file=sys.stderr)
        return 2
    wanted = [v.strip() for v in args.variants.split(",") if v.strip()]
    variants = ["baseline"] + [v for v in VARIANTS if v in wanted and v != "baseline"]
    if args.flops:
        flops = {v: flops_variant(v, args) for v in variants}
        total = sum(r["gpu_hours_at_sustained"] for r in flops.values())
        print(
            json.dumps(
                {
                    "bench": "train_flops",
                    "config": args.config or ["paper"],
                    "gpu_tflops_sustained": args.gpu_tflops,
                    "variants": flops,
                    "paper_study_gpu_hours": round(total, 1) if len(flops) == len(VARIANTS) else None,
                }
            )
        )
        return 0
    results = {v: bench_variant(v, args, device) for v in variants}
    base = results["baseline"]["steps_per_s"]
    hours = {v: round(PAPER_STEPS[v] / r["steps_per_s"] / 3600.0, 2) for v, r in results.items()}
    line = {
        "bench": "train_steps",
        "device": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else f"cpu ({torch.get_num_threads()} threads, {os.cpu_count()} cores)",
        "torch": torch.__version__,
        "config": args.config or ["paper"],
        "width": args.width or None,
        "steps": args.steps,
        "source_image": f"{UWHANDLES_CAMERA.width}x{UWHANDLES_CAMERA.height}",
        "variants": results,
        "ratio_vs_baseline": {v: round(r["steps_per_s"] / base, 3) for v, r in results.items()},
        "paper_study_hours": hours,
        "paper_study_hours_total": round(sum(hours.values()), 1) if len(results) == len(VARIANTS) else None,
    }
    print(json.dumps(line))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
