"""``uwhandles train``: the training loop (single process or ``torchrun`` with DistributedDataParallel).

Each step trains stage 1 on a batch of ROIs (translation + silhouette, or translation + direct
quaternion) and, for the silhouette variants, stage 2 on a batch of perfect rendered silhouettes
(the silhouette bank). A run folder holds:

* ``config.yaml``: the resolved configuration;
* ``metrics.jsonl``: one JSON object per logged step (``kind: train``) and per validation (``kind: val``),
  appended as training goes (a resume first drops the lines after its step);
* ``last.pt`` (every ``checkpoint_every`` steps and at the end; the run resumes from it) and
  ``best.pt`` (lowest validation loss; the final model when there is no validation file);
* ``cache/``: rendered reference views, silhouette bank and silhouette targets (``cache_dir``).

With ``torchrun --nproc_per_node N``, rank 0 renders and writes; every rank trains on its share
of the items (DistributedSampler) and gradients are averaged by DDP.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from numpy.typing import NDArray
from torch import Tensor, nn

from uwhandles.metrics.symmetry import symmetric_rotation_error
from uwhandles.train.checkpoint import load_checkpoint, read_torch_file, save_checkpoint
from uwhandles.train.config import TrainConfig, config_to_yaml
from uwhandles.train.data import Collate, RoiDataset, RoiSet, group_items, load_roi_set, to_device
from uwhandles.train.losses import SymmetryTables, rotation_loss, silhouette_loss, symmetry_tables, translation_losses
from uwhandles.train.model import SilhoNetFisheye, SilhouetteToQuaternion, load_backbone_init
from uwhandles.train.predict import build_networks, infer, poses_from_outputs, resolve_device
from uwhandles.train.references import RenderedData
from vispose.errors import VisposeError
from vispose.io_utils import atomic_write, save_json
from vispose.progress import progress, say


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    best: Path
    last: Path
    steps: int
    first_loss: float
    last_loss: float
    val: dict[str, float] | None


def _init_distributed(device_spec: str) -> tuple[DistInfo, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo(), resolve_device(device_spec)
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() and device_spec != "cpu"
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    if use_cuda:
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    return DistInfo(rank, world, local), device


def _barrier(info: DistInfo) -> None:
    if info.world > 1:
        dist.barrier()


def _batches(
    ds: RoiDataset, batch_size: int, collate: Collate, seed: int, start_step: int, workers: int, info: DistInfo
) -> Iterator[dict[str, Tensor]]:
    """Endless shuffled batches (a new permutation per epoch; resumes with a step-dependent seed)."""
    epoch = start_step
    while True:
        if info.world > 1:
            sampler: Any = torch.utils.data.distributed.DistributedSampler(
                ds, num_replicas=info.world, rank=info.rank, shuffle=True, seed=seed
            )
            sampler.set_epoch(epoch)
        else:
            g = torch.Generator()
            g.manual_seed(seed * 1_000_003 + epoch)
            sampler = torch.utils.data.RandomSampler(ds, generator=g)
        loader = torch.utils.data.DataLoader(
            ds,
            batch_size=batch_size,
            sampler=sampler,
            num_workers=workers,
            collate_fn=collate,
            drop_last=len(ds) >= batch_size * info.world,
            persistent_workers=False,
        )
        yield from loader
        epoch += 1


def stage1_losses(
    cfg: TrainConfig, out: dict[str, Tensor], batch: dict[str, Tensor], tables: SymmetryTables
) -> dict[str, Tensor]:
    """Weighted per-batch losses of stage 1 (``total`` and its parts)."""
    lc = cfg.loss
    off, dist_ = translation_losses(out, batch["offset"], batch["distance"])
    parts = {"offset": off.mean(), "distance": dist_.mean()}
    total = lc.offset * parts["offset"] + lc.distance * parts["distance"]
    if "quat" in out:
        parts["rotation"] = rotation_loss(
            out["quat"], batch["q_apparent"], batch["class_index"], tables, lc.rotation_eps
        ).mean()
        total = total + lc.rotation * parts["rotation"]
    else:
        parts["silhouette"] = silhouette_loss(out["silhouette_logits"], batch["silhouette"]).mean()
        total = total + lc.silhouette * parts["silhouette"]
    parts["total"] = total
    return parts


def _lr(cfg: TrainConfig, base: float, step: int) -> float:
    if cfg.lr_decay_every <= 0:
        return base
    return base * cfg.lr_decay ** (step // cfg.lr_decay_every)


def _write_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite the whole log atomically (at the start of a run or resume)."""
    with atomic_write(path) as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


def _append_metric(path: Path, row: dict[str, Any]) -> None:
    """Append one line (flushed); a torn last line from a crash is skipped by :func:`_read_metrics`."""
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()


def _read_metrics(path: Path, upto: int) -> list[dict[str, Any]]:
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(r, dict) and int(r.get("step", 0)) <= upto:
            rows.append(r)
    return rows


def validate(
    cfg: TrainConfig,
    model: SilhoNetFisheye,
    stage2: SilhouetteToQuaternion | None,
    roiset: RoiSet,
    silhouettes: NDArray[np.uint8] | None,
    tables: SymmetryTables,
    device: torch.device,
) -> dict[str, float]:
    """Validation loss (same weights as training; rotation through stage 2 for silhouette variants)
    and pose errors: mean / median translation error (m) and median symmetric rotation error (deg)."""
    outs = infer(model, stage2, roiset, cfg, device, silhouettes=silhouettes, desc="validating")
    lc = cfg.loss
    off = np.abs(outs["offset"] - np.clip(roiset.offset, -1, 1)).sum(1).mean()
    dist_ = np.mean(np.abs(outs["distance"] - roiset.distance) / roiset.distance)
    q = torch.from_numpy(outs["q_apparent"]).float()
    rot = float(
        rotation_loss(
            q,
            torch.from_numpy(roiset.q_apparent).float(),
            torch.from_numpy(roiset.class_index),
            tables,
            lc.rotation_eps,
        ).mean()
    )
    loss = lc.offset * off + lc.distance * dist_ + lc.rotation * rot
    res: dict[str, float] = {}
    if "silhouette_bce" in outs:
        res["silhouette"] = float(outs["silhouette_bce"].mean())
        loss += lc.silhouette * res["silhouette"]
    R, t = poses_from_outputs(roiset, outs["offset"], outs["distance"], outs["q_apparent"])
    terr = np.linalg.norm(t - roiset.t, axis=1)
    rerr = np.zeros(len(roiset))
    for k, sym in enumerate(roiset.categories.symmetries):
        sel = roiset.class_index == k
        if np.any(sel):
            rerr[sel] = symmetric_rotation_error(R[sel], roiset.R[sel], sym)
    res.update(
        loss=float(loss),
        offset=float(off),
        distance=float(dist_),
        rotation=rot,
        translation_mean_m=float(terr.mean()),
        translation_median_m=float(np.median(terr)),
        rotation_median_deg=float(np.degrees(np.median(rerr))),
    )
    return res


def _subset(roiset: RoiSet, n: int, seed: int) -> NDArray[np.int64]:
    idx = np.arange(len(roiset))
    if 0 < n < len(roiset):
        idx = np.sort(np.random.default_rng(seed).choice(len(roiset), n, replace=False))
    return idx


def _select(roiset: RoiSet, idx: NDArray[np.int64]) -> RoiSet:
    from dataclasses import fields, replace

    per_roi = {f.name for f in fields(roiset)} & {
        "ann_ids",
        "image_row",
        "class_index",
        "boxes",
        "theta0",
        "phi0",
        "half_tan",
        "geometry",
        "offset",
        "distance",
        "q_apparent",
        "R",
        "t",
        "scores",
    }
    return replace(roiset, **{k: getattr(roiset, k)[idx] for k in per_roi})


def _unwrap(m: nn.Module) -> nn.Module:
    return m.module if isinstance(m, nn.parallel.DistributedDataParallel) else m


def train(
    cfg: TrainConfig,
    train_file: str | Path,
    images_dir: str | Path,
    run_dir: str | Path,
    *,
    val_file: str | Path | None = None,
    val_images: str | Path | None = None,
    init: str | Path | None = None,
    resume: bool = True,
) -> TrainResult:
    """Train ``cfg.variant`` on ``train_file`` (a ``vispose export`` COCO file) into ``run_dir``."""
    run = Path(run_dir)
    info, device = _init_distributed(cfg.device)
    torch.manual_seed(cfg.seed + info.rank)
    last_path, best_path = run / "last.pt", run / "best.pt"
    metrics_path = run / "metrics.jsonl"

    resumed: dict[str, Any] | None = None
    if resume and last_path.is_file():
        resumed = load_checkpoint(last_path)
        if resumed["config"].get("variant") != cfg.variant:
            raise VisposeError(
                f"run folder holds a {resumed['config'].get('variant')!r} run, not {cfg.variant!r}",
                path=last_path,
                hint="use another -o folder, or --restart",
            )

    ds_kw: dict[str, Any] = {
        "downsample": cfg.effective_downsample,
        "base_variant": cfg.base_variant,
        "roi_box": cfg.roi_box,
    }
    train_set = load_roi_set(train_file, images_dir, min_visib_fract=cfg.min_visib_fract, **ds_kw)
    if len(train_set) == 0:
        raise VisposeError("no usable training ROIs", path=train_file, hint="check min_visib_fract and the bbox fields")
    cats = train_set.categories
    val_set = None
    if val_file is not None:
        val_set = load_roi_set(
            val_file, val_images or images_dir, categories=cats, min_visib_fract=cfg.min_visib_fract, **ds_kw
        )
        val_set = _select(val_set, _subset(val_set, cfg.max_val_samples, cfg.seed))
        if len(val_set) == 0:
            val_set = None

    cache_dir = Path(cfg.cache_dir) if cfg.cache_dir else run / "cache"
    rendered = RenderedData(cfg, cats, Path(train_file), cache_dir)
    if info.main:
        run.mkdir(parents=True, exist_ok=True)
        with atomic_write(run / "config.yaml") as f:
            f.write(config_to_yaml(cfg))
    # rank 0 renders into the cache first; the others then read it
    for phase in (0, 1):
        if (phase == 0) == info.main:
            references = rendered.references()
            train_sil = None if cfg.direct else rendered.silhouette_targets(train_set)
            val_sil = None if (cfg.direct or val_set is None) else rendered.silhouette_targets(val_set)
            bank = None if cfg.direct else rendered.silhouette_bank()
        _barrier(info)
    rendered.release()

    distance_scale = float(np.median(train_set.distance))
    model, stage2 = build_networks(cfg, len(cats), torch.from_numpy(references), distance_scale)
    if init is not None and resumed is None:
        state = read_torch_file(init, "backbone checkpoint")
        if isinstance(state, dict) and isinstance(state.get("model"), dict):
            state = state["model"]
        if not isinstance(state, dict):
            raise VisposeError("backbone checkpoint is not a state dict", path=init)
        try:
            n = load_backbone_init(model.backbone, state, str(init))
        except (ValueError, RuntimeError) as exc:
            raise VisposeError(
                str(exc).splitlines()[0], path=init, hint="--init needs VGG16 convolutions of the configured width"
            ) from None
        say(f"initialised {n} backbone tensors from {init}")
    model.to(device)
    if stage2 is not None:
        stage2.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    opt2 = torch.optim.Adam(stage2.parameters(), lr=cfg.stage2.lr) if stage2 is not None else None
    start, best_val = 0, math.inf
    if resumed is not None:
        try:
            model.load_state_dict(resumed["model"])
            opt.load_state_dict(resumed["optimizer"])
            if stage2 is not None and opt2 is not None:
                stage2.load_state_dict(resumed["stage2"])
                opt2.load_state_dict(resumed["optimizer2"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise VisposeError(
                f"cannot resume: the run's networks differ from this config ({str(exc).splitlines()[0][:120]})",
                path=last_path,
                hint="use the run's config.yaml, another -o folder, or --restart",
            ) from None
        start, best_val = int(resumed["step"]), float(resumed.get("best_val", math.inf))
        say(f"resuming {run} at step {start}")
    tables = symmetry_tables(cats.symmetries)
    tables_dev = tables.to(device)
    net: nn.Module = model
    net2: nn.Module | None = stage2
    if info.world > 1:
        ids = [device.index] if device.type == "cuda" else None
        net = nn.parallel.DistributedDataParallel(model, device_ids=ids)
        if stage2 is not None:
            net2 = nn.parallel.DistributedDataParallel(stage2, device_ids=ids)

    items = group_items(train_set, per_roi=cfg.base_variant == "perspective")
    ds = RoiDataset(train_set, items, train_sil, cache_images=cfg.cache_images)
    batches = _batches(ds, cfg.effective_batch_size, Collate(train_set), cfg.seed, start, cfg.num_workers, info)
    if bank is not None:
        bank_masks = torch.from_numpy(bank[0]).to(device)
        bank_q = torch.from_numpy(bank[1]).float().to(device)
        bank_cls = torch.from_numpy(bank[2]).to(device)
    gen = torch.Generator(device="cpu")
    gen.manual_seed(cfg.seed * 7919 + start + info.rank)

    if info.main:
        _write_metrics(metrics_path, _read_metrics(metrics_path, start) if resumed is not None else [])
    first_loss = last_loss = math.nan
    val_res: dict[str, float] | None = None
    running: dict[str, float] = {}
    n_running = 0
    t0 = time.perf_counter()

    def checkpoint(step: int, path: Path) -> None:
        payload: dict[str, Any] = {
            "config": cfg.to_dict(),
            "categories": cats.to_dict(),
            "references": torch.from_numpy(references),
            "distance_scale": distance_scale,
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "step": step,
            "best_val": best_val,
        }
        if stage2 is not None and opt2 is not None:
            payload["stage2"] = stage2.state_dict()
            payload["optimizer2"] = opt2.state_dict()
        save_checkpoint(path, payload)

    model.train()
    if stage2 is not None:
        stage2.train()
    step = start
    for step in progress(
        range(start + 1, cfg.iterations + 1), desc=f"training {cfg.variant}", total=cfg.iterations - start, unit="step"
    ):
        for g in opt.param_groups:
            g["lr"] = _lr(cfg, cfg.lr, step)
        batch = to_device(next(batches), device)
        parts = stage1_losses(cfg, net(batch), batch, tables_dev)
        opt.zero_grad(set_to_none=True)
        parts["total"].backward()
        if cfg.grad_clip > 0:
            nn.utils.clip_grad_norm_(model.parameters(), cfg.grad_clip)
        opt.step()
        logs = {k: float(v.detach()) for k, v in parts.items()}
        if net2 is not None and opt2 is not None:
            for g in opt2.param_groups:
                g["lr"] = _lr(cfg, cfg.stage2.lr, step)
            pick = torch.randint(0, bank_masks.shape[0], (cfg.stage2.batch_size,), generator=gen).to(device)
            sil = bank_masks.index_select(0, pick).float().div(255.0).unsqueeze(1)
            q = net2(sil, bank_cls[pick])
            l2 = rotation_loss(q, bank_q[pick], bank_cls[pick], tables_dev, cfg.loss.rotation_eps).mean()
            opt2.zero_grad(set_to_none=True)
            l2.backward()
            if cfg.grad_clip > 0:
                nn.utils.clip_grad_norm_(stage2.parameters(), cfg.grad_clip)  # type: ignore[union-attr]
            opt2.step()
            logs["stage2_rotation"] = float(l2.detach())
        if not math.isfinite(logs["total"]):
            raise VisposeError(
                f"training diverged at step {step} (loss {logs['total']})", hint="lower lr in the config"
            )
        for k, v in logs.items():
            running[k] = running.get(k, 0.0) + v
        n_running += 1
        if math.isnan(first_loss):
            first_loss = logs["total"]
        last_loss = logs["total"]
        if info.main and (step % cfg.log_every == 0 or step == cfg.iterations):
            row = {
                "kind": "train",
                "step": step,
                "lr": _lr(cfg, cfg.lr, step),
                "time_s": round(time.perf_counter() - t0, 3),
            }
            row.update({k: v / n_running for k, v in running.items()})
            running, n_running = {}, 0
            _append_metric(metrics_path, row)
        if info.main and val_set is not None and (step % cfg.val_every == 0 or step == cfg.iterations):
            val_res = validate(cfg, model, stage2, val_set, val_sil, tables, device)
            _append_metric(metrics_path, {"kind": "val", "step": step, **val_res})
            if val_res["loss"] < best_val:
                best_val = val_res["loss"]
                checkpoint(step, best_path)
        if info.main and (step % cfg.checkpoint_every == 0 or step == cfg.iterations):
            checkpoint(step, last_path)
    if info.main:
        if step == start:  # nothing left to train: refresh the final checkpoint
            checkpoint(step, last_path)
        if val_set is None or not best_path.is_file():
            checkpoint(step, best_path)
        summary = {
            "variant": cfg.variant,
            "steps": step,
            "first_loss": first_loss if math.isfinite(first_loss) else None,
            "last_loss": last_loss if math.isfinite(last_loss) else None,
            "best_val_loss": best_val if math.isfinite(best_val) else None,
            "val": val_res,
            "train_rois": len(train_set),
            "val_rois": len(val_set) if val_set is not None else 0,
            "seconds": round(time.perf_counter() - t0, 2),
        }
        save_json(run / "summary.json", summary)
    _barrier(info)
    return TrainResult(run, best_path, last_path, step, first_loss, last_loss, val_res)


__all__ = ["DistInfo", "TrainResult", "stage1_losses", "train", "validate"]
