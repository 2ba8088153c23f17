"""The logs of a training run folder: ``metrics.jsonl`` (one JSON object per logged step and per
validation, appended as training goes; a resume first drops the lines after its step) and
``summary.json``."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

from uwhandles.train.config import TrainConfig
from uwhandles.train.data import RoiSet
from vispose.io_utils import atomic_write, save_json


def write_metrics(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite the whole log atomically (at the start of a run or resume)."""
    with atomic_write(path) as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")


def append_metric(path: Path, row: dict[str, Any]) -> None:
    """Append one line (flushed); a torn last line from a crash is skipped by :func:`read_metrics`."""
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(row) + "\n")
        f.flush()


def read_metrics(path: Path, upto: int, stage2_upto: int | None = None) -> list[dict[str, Any]]:
    """The rows of ``metrics.jsonl`` up to step ``upto`` (a resume drops what came after), and of
    a separate stage 2's rows (``kind: stage2``) those up to its step ``stage2_upto``."""
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not isinstance(r, dict) or int(r.get("step", 0)) > upto:
            continue
        if stage2_upto is not None and r.get("kind") == "stage2" and int(r.get("stage2_step", 0)) > stage2_upto:
            continue
        rows.append(r)
    return rows


class TrainLog:
    """Running means of the step losses, written to ``metrics.jsonl`` every ``log_every`` steps."""

    def __init__(self, path: Path, t0: float) -> None:
        self.path, self.t0 = path, t0
        self.running: dict[str, float] = {}
        self.n = 0
        self.first_loss = self.last_loss = math.nan

    def add(self, logs: dict[str, float]) -> None:
        for k, v in logs.items():
            self.running[k] = self.running.get(k, 0.0) + v
        self.n += 1
        if math.isnan(self.first_loss):
            self.first_loss = logs["total"]
        self.last_loss = logs["total"]

    def write(self, step: int, lr: float) -> None:
        row = {"kind": "train", "step": step, "lr": lr, "time_s": round(time.perf_counter() - self.t0, 3)}
        row.update({k: v / self.n for k, v in self.running.items()})
        self.running, self.n = {}, 0
        append_metric(self.path, row)


def write_summary(
    run: Path,
    cfg: TrainConfig,
    step: int,
    log: TrainLog,
    best_val: float,
    val_res: dict[str, float] | None,
    train_set: RoiSet,
    val_set: RoiSet | None,
    resumed_at: int = 0,
    best_step: int | None = None,
) -> None:
    """``summary.json``: the run's losses, last validation and ROI counts, and what a rerun must
    match to give the same numbers: the torch threads (CPU reductions are split by thread, so
    another count gives other floats) and the step it resumed at (0: none; a resume reshuffles
    the data order). ``best_step``: the step ``best.pt`` holds."""
    import torch

    summary = {
        "variant": cfg.variant,
        "steps": step,
        "first_loss": log.first_loss if math.isfinite(log.first_loss) else None,
        "last_loss": log.last_loss if math.isfinite(log.last_loss) else None,
        "best_metric": cfg.best_metric,
        "best_val_score": best_val if math.isfinite(best_val) else None,  # minus ADD-S AUC, or the loss
        "best_step": step if best_step is None else best_step,
        "val": val_res,
        "train_rois": len(train_set),
        "val_rois": len(val_set) if val_set is not None else 0,
        "seconds": round(time.perf_counter() - log.t0, 2),
        "torch_threads": torch.get_num_threads(),
        "resumed_at": resumed_at,
    }
    save_json(run / "summary.json", summary)


__all__ = ["TrainLog", "append_metric", "read_metrics", "write_metrics", "write_summary"]
