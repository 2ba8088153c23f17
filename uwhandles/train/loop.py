"""``uwhandles train``: the training loop (single process or ``torchrun`` with DistributedDataParallel).

Each step trains stage 1 on a batch of (image, ROI) pairs (translation + silhouette, or translation
+ direct quaternion) and, for the silhouette variants, stage 2 on a batch of perfect rendered
silhouettes (the training objects' ground-truth silhouettes in the canonical frame). A run folder holds:

* ``config.yaml``: the resolved configuration;
* ``metrics.jsonl``: one JSON object per logged step (``kind: train``) and per validation (``kind: val``),
  appended as training goes (a resume first drops the lines after its step);
* ``last.pt`` (every ``checkpoint_every`` steps and at the end; the run resumes from it) and
  ``best.pt`` (the best validation pass by ``best_metric``: ADD-S AUC by default, or the loss;
  the final model when there is no validation file);
* ``cache/``: rendered reference views, silhouette bank and silhouette targets (``cache_dir``).

With ``torchrun --nproc_per_node N``, rank 0 renders and writes; every rank trains on its share
of the items (DistributedSampler) and gradients are averaged by DDP.
"""

from __future__ import annotations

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
from torch import Tensor

from uwhandles.metrics.auc import AUC_MAX_THRESHOLD, vocap_auc
from uwhandles.metrics.pose_errors import AddsIndex
from uwhandles.metrics.symmetry import symmetric_rotation_error
from uwhandles.train import RUN_FOLDER_KIND
from uwhandles.train.batches import Collate, RoiDataset, group_items, to_device
from uwhandles.train.checkpoint import load_checkpoint, save_checkpoint
from uwhandles.train.config import TrainConfig, config_to_yaml
from uwhandles.train.data import RoiSet, load_roi_set
from uwhandles.train.losses import SymmetryTables, rotation_loss, symmetry_tables, translation_losses
from uwhandles.train.model import SilhoNetFisheye
from uwhandles.train.predict import infer, poses_from_outputs, resolve_device
from uwhandles.train.references import RenderedData
from uwhandles.train.runlog import TrainLog, append_metric, read_metrics, write_metrics, write_summary
from uwhandles.train.stage2net import SilhouetteToQuaternion
from uwhandles.train.step import Networks, Stage2Batches, lr_at, make_networks, stage2_step, train_step
from vispose import spherical
from vispose.errors import VisposeError
from vispose.io_utils import atomic_write
from vispose.output_marker import mark_output
from vispose.progress import progress, say
from vispose.transforms import quat_to_matrix


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    owns_group: bool = False  # this run initialised the process group (and so destroys it)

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
    #: Whether this process is rank 0 (the one that reports; the losses are the ranks' mean).
    main: bool = True


def mean_over_ranks(values: list[float], info: DistInfo, device: torch.device) -> list[float]:
    """``values`` averaged over the ``torchrun`` processes (every rank must call it); as is alone."""
    if info.world <= 1:
        return list(values)
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return [float(v) / info.world for v in t.cpu()]


def _init_distributed(device_spec: str) -> tuple[DistInfo, torch.device]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo(), resolve_device(device_spec)
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() and device_spec != "cpu"
    owns = not dist.is_initialized()
    if owns:
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    if use_cuda:
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    return DistInfo(rank, world, local, owns), device


def _end_distributed(info: DistInfo) -> None:
    """Destroy the process group this run made: left to the interpreter's exit, gloo's threads
    were sometimes torn down unjoined ("terminate called without an active exception", SIGABRT
    of a rank after a finished run, under load)."""
    if info.owns_group and dist.is_initialized():
        dist.destroy_process_group()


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


#: Model surface points per category for the validation ADD-S.
VAL_POINTS = 500


def _pose_errors(
    roiset: RoiSet, R: NDArray[np.float64], t: NDArray[np.float64], points: list[NDArray[np.float64]] | None
) -> dict[str, float]:
    """Translation (m), orientation on ``R`` and on ``R_p`` (deg), the fractions (percent) under the
    tables' thresholds that ``best_metric`` may pick (translation < 5 cm, Table I; ``R_p`` < 10 deg,
    Table II) and ADD-S AUC (percent) of poses ``R, t``."""
    terr = np.linalg.norm(t - roiset.t, axis=1)
    rerr = np.zeros(len(roiset))
    aerr = np.zeros(len(roiset))
    adds = np.zeros(len(roiset))
    R_p = spherical.apparent_rotation(R, t)
    for k, sym in enumerate(roiset.categories.symmetries):
        sel = roiset.class_index == k
        if np.any(sel):
            rerr[sel] = symmetric_rotation_error(R[sel], roiset.R[sel], sym)
            aerr[sel] = symmetric_rotation_error(R_p[sel], quat_to_matrix(roiset.q_apparent[sel]), sym)
            if points is not None:
                adds[sel] = AddsIndex(points[k]).adds(R[sel], t[sel], roiset.R[sel], roiset.t[sel])
    out = {
        "translation_mean_m": float(terr.mean()),
        "translation_median_m": float(np.median(terr)),
        "rotation_median_deg": float(np.degrees(np.median(rerr))),
        "rotation_apparent_median_deg": float(np.degrees(np.median(aerr))),
        "translation_5cm": 100.0 * float(np.mean(terr < 0.05)),
        "rotation_10deg": 100.0 * float(np.mean(aerr < np.radians(10.0))),
    }
    if points is not None:
        out["adds_auc"] = 100.0 * float(vocap_auc(adds, AUC_MAX_THRESHOLD))
    return out


def validate(
    cfg: TrainConfig,
    model: SilhoNetFisheye,
    stage2: SilhouetteToQuaternion | None,
    roiset: RoiSet,
    silhouettes: NDArray[np.uint8] | None,
    tables: SymmetryTables,
    device: torch.device,
    points: list[NDArray[np.float64]] | None = None,
) -> dict[str, float]:
    """Validation loss (the training losses and weights, :func:`translation_losses` included;
    rotation through stage 2 for silhouette variants), pose errors (translation, orientation on
    ``R`` and ``R_p``, the tables' threshold fractions) and, with model ``points`` per class, the
    ADD-S AUC; ``score`` is what ``best.pt`` minimises (minus the ``best_metric`` percentage, or the
    loss)."""
    outs = infer(model, stage2, roiset, cfg, device, silhouettes=silhouettes, desc="validating")
    lc = cfg.loss
    off_t, dist_t = translation_losses(
        {"offset_raw": torch.from_numpy(outs["offset_raw"]), "distance": torch.from_numpy(outs["distance"])},
        torch.from_numpy(roiset.offset),
        torch.from_numpy(roiset.distance),
    )
    off, dist_ = float(off_t.mean()), float(dist_t.mean())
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
    res.update(loss=float(loss), offset=float(off), distance=float(dist_), rotation=rot)
    res.update(_pose_errors(roiset, R, t, points))
    res["score"] = -res[cfg.best_metric] if cfg.best_metric in res and cfg.best_metric != "loss" else res["loss"]
    return res


def _subset(roiset: RoiSet, n: int, seed: int) -> NDArray[np.int64]:
    idx = np.arange(len(roiset))
    if 0 < n < len(roiset):
        idx = np.sort(np.random.default_rng(seed).choice(len(roiset), n, replace=False))
    return idx


def _resumable(run: Path, cfg: TrainConfig, resume: bool) -> dict[str, Any] | None:
    """The run folder's ``last.pt`` when resuming (it must hold a run of the same variant)."""
    last_path = run / "last.pt"
    if not (resume and last_path.is_file()):
        return None
    resumed = load_checkpoint(last_path)
    if resumed["config"].get("variant") != cfg.variant:
        raise VisposeError(
            f"run folder holds a {resumed['config'].get('variant')!r} run, not {cfg.variant!r}",
            path=last_path,
            hint="use another -o folder, or --restart",
        )
    return resumed


def _load_sets(
    cfg: TrainConfig,
    train_file: str | Path,
    images_dir: str | Path,
    val_file: str | Path | None,
    val_images: str | Path | None,
) -> tuple[RoiSet, RoiSet | None]:
    """The training ROIs and (``max_val_samples`` of) the validation ROIs, in the training classes."""
    ds_kw: dict[str, Any] = {
        "downsample": cfg.effective_downsample,
        "base_variant": cfg.base_variant,
        "roi_box": cfg.roi_box,
    }
    filters: dict[str, Any] = {
        "min_visib_fract": cfg.min_visib_fract,
        "min_roi_area": cfg.min_roi_area,
        "min_roi_fill": cfg.min_roi_fill,
    }
    train_set = load_roi_set(train_file, images_dir, **filters, **ds_kw)
    if len(train_set) == 0:
        raise VisposeError("no usable training ROIs", path=train_file, hint="check min_visib_fract and the bbox fields")
    if val_file is None:
        return train_set, None
    val_set = load_roi_set(
        val_file,
        val_images or images_dir,
        categories=train_set.categories,
        **filters,
        **ds_kw,
    )
    val_set = val_set.select(_subset(val_set, cfg.max_val_samples, cfg.seed))
    return train_set, (val_set if len(val_set) else None)


@dataclass
class _Rendered:
    """What training needs rendered: reference views, and for the silhouette variants the
    silhouette targets of both sets and the stage-2 silhouette bank (masks, quaternions, classes)."""

    references: NDArray[Any]
    train_silhouettes: NDArray[np.uint8] | None
    val_silhouettes: NDArray[np.uint8] | None
    bank: tuple[NDArray[Any], NDArray[Any], NDArray[Any]] | None
    points: list[NDArray[np.float64]]


def _render_all(cfg: TrainConfig, rendered: RenderedData, train_set: RoiSet, val_set: RoiSet | None) -> _Rendered:
    """Everything a run of ``cfg`` renders or samples, by one rule (:func:`train`, :func:`render_caches`)."""
    return _Rendered(
        rendered.references(),
        rendered.silhouette_targets(train_set) if cfg.predicts_silhouettes else None,
        None if (not cfg.predicts_silhouettes or val_set is None) else rendered.silhouette_targets(val_set),
        None if cfg.direct else rendered.silhouette_bank(train_set),
        rendered.surface_points(VAL_POINTS),
    )


def _render(
    cfg: TrainConfig,
    info: DistInfo,
    run: Path,
    train_file: str | Path,
    train_set: RoiSet,
    val_set: RoiSet | None,
    allow_outside: bool = False,
) -> _Rendered:
    """Write ``config.yaml``, then render into the cache: rank 0 first, the other ranks then read it."""
    cache_dir = Path(cfg.cache_dir) if cfg.cache_dir else run / "cache"
    rendered = RenderedData(cfg, train_set.categories, Path(train_file), cache_dir, allow_outside=allow_outside)
    if info.main:
        run.mkdir(parents=True, exist_ok=True)
        mark_output(run, RUN_FOLDER_KIND)
        with atomic_write(run / "config.yaml") as f:
            f.write(config_to_yaml(cfg))
    out: _Rendered | None = None
    for phase in (0, 1):
        if (phase == 0) == info.main:
            out = _render_all(cfg, rendered, train_set, val_set)
        _barrier(info)
    rendered.release()
    assert out is not None
    return out


def render_caches(
    cfg: TrainConfig, train_file: str | Path, images_dir: str | Path, *, val_file: str | Path | None = None
) -> Path:
    """Render into ``cfg.cache_dir`` everything :func:`train` of ``cfg`` renders or samples (the meshes'
    arrays, reference views, silhouette targets and bank, validation points), without training: a
    machine that has these caches trains ``cfg`` without trimesh or GL (``bench/pilot_prepare.py``)."""
    if not cfg.cache_dir:
        raise VisposeError("render_caches needs cache_dir set", key="cache_dir")
    train_set, val_set = _load_sets(cfg, train_file, images_dir, val_file, None)
    rendered = RenderedData(cfg, train_set.categories, Path(train_file), Path(cfg.cache_dir))
    try:
        _render_all(cfg, rendered, train_set, val_set)
    finally:
        rendered.release()
    return Path(cfg.cache_dir)


def _due(step: int, every: int, last: int) -> bool:
    return step % every == 0 or step == last


@dataclass
class _Run:
    """What the phases of :func:`train` share: the run's paths, networks and the state a
    checkpoint records (``stage2_step``: steps of the separate stage-2 phase done; ``best_step``:
    the step ``best.pt`` holds)."""

    cfg: TrainConfig
    info: DistInfo
    run: Path
    nets: Networks
    payload: Any
    best_val: float = math.inf
    stage2_step: int = 0
    best_step: int = 0

    def checkpoint(self, step: int, path: Path) -> None:
        payload = self.payload()
        state = {"step": step, "best_val": self.best_val, "stage2_step": self.stage2_step, "best_step": self.best_step}
        save_checkpoint(path, {**payload, **state})


def _train_stage2_first(r: _Run, start: int, tables_dev: SymmetryTables, batches: Stage2Batches) -> None:
    """``stage2.schedule: separate`` (SilhoNet): stage 2 trained on its own for its iterations at its
    batch size before stage 1 (it needs no stage-1 output); logged as ``kind: stage2``, resumable."""
    cfg, total = r.cfg, r.cfg.effective_stage2_iterations
    metrics = r.run / "metrics.jsonl"
    running: list[float] = []
    r.nets.stage2.train()  # type: ignore[union-attr]
    for k in progress(range(r.stage2_step + 1, total + 1), desc="training stage 2", total=total - r.stage2_step):
        running.append(stage2_step(cfg, r.nets, k, tables_dev, batches))
        r.stage2_step = k
        if r.info.main and _due(k, cfg.log_every, total):
            row = {"kind": "stage2", "step": start, "stage2_step": k, "stage2_rotation": float(np.mean(running))}
            append_metric(metrics, row)
            running = []
        if r.info.main and _due(k, cfg.checkpoint_every, total):
            r.checkpoint(start, r.run / "last.pt")


def _write_final(
    r: _Run,
    step: int,
    start: int,
    log: TrainLog,
    val_res: dict[str, float] | None,
    train_set: RoiSet,
    val_set: RoiSet | None,
) -> None:
    """The main process's last files: ``last.pt`` refreshed when nothing was left to train,
    ``best.pt`` = the final model without validation, and the run summary."""
    last_path, best_path = r.run / "last.pt", r.run / "best.pt"
    if step == start:  # nothing left to train: refresh the final checkpoint
        r.checkpoint(step, last_path)
    if val_set is None or not best_path.is_file():
        r.best_step = step
        r.checkpoint(step, best_path)
    write_summary(
        r.run, r.cfg, step, log, r.best_val, val_res, train_set, val_set, resumed_at=start, best_step=r.best_step
    )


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
    allow_outside: bool = False,
) -> TrainResult:
    """Train ``cfg.variant`` on the COCO export ``train_file`` into ``run_dir`` (``allow_outside``: model files outside it)."""
    run = Path(run_dir)
    info, device = _init_distributed(cfg.device)
    torch.manual_seed(cfg.seed + info.rank)
    last_path, best_path = run / "last.pt", run / "best.pt"
    metrics_path = run / "metrics.jsonl"
    resumed = _resumable(run, cfg, resume)
    train_set, val_set = _load_sets(cfg, train_file, images_dir, val_file, val_images)
    cats = train_set.categories
    rendered = _render(cfg, info, run, train_file, train_set, val_set, allow_outside)
    distance_scale = float(np.median(train_set.distance))
    nets = make_networks(
        cfg, info.world, device, len(cats), rendered.references, distance_scale, init if resumed is None else None
    )
    r = _Run(cfg, info, run, nets, lambda: nets.payload(cfg, cats, rendered.references, distance_scale))
    start = 0
    if resumed is not None:
        start, r.best_val = nets.restore(resumed, last_path)
        r.best_step = int(resumed.get("best_step", 0))
        r.stage2_step = int(resumed.get("stage2_step", 0))
        say(f"resuming {run} at step {start}")
    tables = symmetry_tables(cats.symmetries)
    tables_dev = tables.to(device)
    items = group_items(train_set, per_roi=True)  # a batch counts (image, ROI) pairs in every variant
    ds = RoiDataset(train_set, items, rendered.train_silhouettes, cache_images=cfg.cache_images)
    batches = _batches(
        ds, cfg.effective_batch_size, Collate(train_set, cfg.augment), cfg.seed, start, cfg.num_workers, info
    )
    seed2 = cfg.seed * 7919 + start + r.stage2_step + info.rank
    stage2_batches = (
        Stage2Batches(rendered.bank, device, seed2, cfg.stage2.batch_size) if rendered.bank is not None else None
    )
    if info.main:
        write_metrics(metrics_path, read_metrics(metrics_path, start, r.stage2_step) if resumed is not None else [])
    if stage2_batches is not None and cfg.stage2.schedule == "separate":
        _train_stage2_first(r, start, tables_dev, stage2_batches)
        stage2_batches = None  # trained: stage 1 alone from here
    log = TrainLog(metrics_path, time.perf_counter())
    val_res: dict[str, float] | None = None
    nets.model.train()
    if nets.stage2 is not None:
        nets.stage2.train()
    step = start
    for step in progress(
        range(start + 1, cfg.iterations + 1), desc=f"training {cfg.variant}", total=cfg.iterations - start, unit="step"
    ):
        log.add(train_step(cfg, nets, step, to_device(next(batches), device), tables_dev, stage2_batches))
        if info.main and _due(step, cfg.log_every, cfg.iterations):
            log.write(step, lr_at(cfg, cfg.lr, step))
        if info.main and val_set is not None and _due(step, cfg.val_every, cfg.iterations):
            val_res = validate(
                cfg, nets.model, nets.stage2, val_set, rendered.val_silhouettes, tables, device, rendered.points
            )
            append_metric(metrics_path, {"kind": "val", "step": step, **val_res})
            if val_res["score"] < r.best_val:
                r.best_val, r.best_step = val_res["score"], step
                r.checkpoint(step, best_path)
        if info.main and _due(step, cfg.checkpoint_every, cfg.iterations):
            r.checkpoint(step, last_path)
    log.first_loss, log.last_loss = mean_over_ranks([log.first_loss, log.last_loss], info, device)
    if info.main:
        _write_final(r, step, start, log, val_res, train_set, val_set)
    _barrier(info)
    _end_distributed(info)
    return TrainResult(run, best_path, last_path, step, log.first_loss, log.last_loss, val_res, info.main)


__all__ = ["DistInfo", "TrainResult", "mean_over_ranks", "render_caches", "train", "validate"]
