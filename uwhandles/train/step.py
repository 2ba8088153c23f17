"""One training step of ``uwhandles train``: the networks and their optimizers, the stage-1
losses, the stage-2 batches drawn from the silhouette bank, and the learning-rate schedule."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from uwhandles.train.backbone import load_backbone_init
from uwhandles.train.checkpoint import read_torch_file
from uwhandles.train.config import TrainConfig
from uwhandles.train.losses import SymmetryTables, rotation_loss, silhouette_loss, translation_losses
from uwhandles.train.model import SilhoNetFisheye
from uwhandles.train.predict import build_networks
from uwhandles.train.stage2net import SilhouetteToQuaternion
from vispose.errors import VisposeError
from vispose.progress import say


def stage1_losses(
    cfg: TrainConfig, out: dict[str, Tensor], batch: dict[str, Tensor], tables: SymmetryTables
) -> dict[str, Tensor]:
    """Weighted per-batch losses of stage 1 (``total`` and its parts): translation, and the rotation
    (``_direct``, ``_hybrid``) and / or silhouette (silhouette variants, ``_hybrid``: there the
    silhouette is an auxiliary loss, its decoder unused at test time)."""
    lc = cfg.loss
    off, dist_ = translation_losses(out, batch["offset"], batch["distance"])
    parts = {"offset": off.mean(), "distance": dist_.mean()}
    total = lc.offset * parts["offset"] + lc.distance * parts["distance"]
    if "quat" in out:
        parts["rotation"] = rotation_loss(
            out["quat"], batch["q_apparent"], batch["class_index"], tables, lc.rotation_eps
        ).mean()
        total = total + lc.rotation * parts["rotation"]
    if "silhouette_logits" in out:
        parts["silhouette"] = silhouette_loss(out["silhouette_logits"], batch["silhouette"]).mean()
        total = total + lc.silhouette * parts["silhouette"]
    parts["total"] = total
    return parts


def lr_at(cfg: TrainConfig, base: float, step: int) -> float:
    if cfg.lr_decay_every <= 0:
        return base
    return base * cfg.lr_decay ** (step // cfg.lr_decay_every)


def init_backbone(model: SilhoNetFisheye, init: str | Path) -> None:
    """``--init``: the backbone's convolutions from a VGG16 state dict (or a checkpoint holding one)."""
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


@dataclass
class Networks:
    """Both stages, their optimizers, and the modules a step runs (DDP-wrapped with several ranks)."""

    model: SilhoNetFisheye
    stage2: SilhouetteToQuaternion | None
    opt: torch.optim.Optimizer
    opt2: torch.optim.Optimizer | None
    net: nn.Module
    net2: nn.Module | None

    def restore(self, resumed: dict[str, Any], last_path: Path) -> tuple[int, float]:
        """Load a resumed run's weights and optimizer states; returns its step and best validation loss."""
        try:
            self.model.load_state_dict(resumed["model"])
            self.opt.load_state_dict(resumed["optimizer"])
            if self.stage2 is not None and self.opt2 is not None:
                self.stage2.load_state_dict(resumed["stage2"])
                self.opt2.load_state_dict(resumed["optimizer2"])
        except (KeyError, RuntimeError, ValueError) as exc:
            raise VisposeError(
                f"cannot resume: the run's networks differ from this config ({str(exc).splitlines()[0][:120]})",
                path=last_path,
                hint="use the run's config.yaml, another -o folder, or --restart",
            ) from None
        return int(resumed["step"]), float(resumed.get("best_val", math.inf))

    def payload(self, cfg: TrainConfig, cats: Any, references: NDArray[Any], distance_scale: float) -> dict[str, Any]:
        """A checkpoint's contents but for ``step`` and ``best_val``."""
        payload: dict[str, Any] = {
            "config": cfg.to_dict(),
            "categories": cats.to_dict(),
            "references": torch.from_numpy(references),
            "distance_scale": distance_scale,
            "model": self.model.state_dict(),
            "optimizer": self.opt.state_dict(),
        }
        if self.stage2 is not None and self.opt2 is not None:
            payload["stage2"] = self.stage2.state_dict()
            payload["optimizer2"] = self.opt2.state_dict()
        return payload


def make_networks(
    cfg: TrainConfig,
    world: int,
    device: torch.device,
    n_classes: int,
    references: NDArray[Any],
    distance_scale: float,
    init: str | Path | None,
) -> Networks:
    """Build both stages (``init`` loads the backbone), move them to ``device``, make the optimizers;
    with ``world`` > 1 ranks the modules a step runs are DDP-wrapped."""
    model, stage2 = build_networks(cfg, n_classes, torch.from_numpy(references), distance_scale)
    if init is not None:
        init_backbone(model, init)
    elif cfg.model.norm == "none":
        say(
            "model.norm is none and no --init: a plain VGG16 trained from scratch learns slowly;"
            " SilhoNet starts from ImageNet weights (--init vgg16.pth, torchvision's file)"
        )
    model.to(device)
    if stage2 is not None:
        stage2.to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    opt2 = torch.optim.Adam(stage2.parameters(), lr=cfg.stage2.lr) if stage2 is not None else None
    net: nn.Module = model
    net2: nn.Module | None = stage2
    if world > 1:
        ids = [device.index] if device.type == "cuda" else None
        net = nn.parallel.DistributedDataParallel(model, device_ids=ids)
        if stage2 is not None:
            net2 = nn.parallel.DistributedDataParallel(stage2, device_ids=ids)
    return Networks(model, stage2, opt, opt2, net, net2)


class Stage2Batches:
    """Random batches of the silhouette bank for stage 2 (a seeded CPU generator picks them)."""

    def __init__(
        self, bank: tuple[NDArray[Any], NDArray[Any], NDArray[Any]], device: torch.device, seed: int, batch_size: int
    ) -> None:
        self.masks = torch.from_numpy(bank[0]).to(device)
        self.q = torch.from_numpy(bank[1]).float().to(device)
        self.cls = torch.from_numpy(bank[2]).to(device)
        self.device, self.batch_size = device, batch_size
        self.gen = torch.Generator(device="cpu")
        self.gen.manual_seed(seed)

    def next(self) -> tuple[Tensor, Tensor, Tensor]:
        """``(silhouettes (B, 1, H, W) in [0, 1], quaternions (B, 4), classes (B,))``."""
        pick = torch.randint(0, self.masks.shape[0], (self.batch_size,), generator=self.gen).to(self.device)
        return self.masks.index_select(0, pick).float().div(255.0).unsqueeze(1), self.q[pick], self.cls[pick]


def stage2_step(
    cfg: TrainConfig, nets: Networks, step: int, tables_dev: SymmetryTables, stage2_batches: Stage2Batches
) -> float:
    """One optimisation step of stage 2 on a batch of ``stage2.batch_size`` bank silhouettes; its loss."""
    if nets.net2 is None or nets.opt2 is None or nets.stage2 is None:
        raise ValueError("this variant has no stage 2")
    for g in nets.opt2.param_groups:
        g["lr"] = lr_at(cfg, cfg.stage2.lr, step)
    sil, q_target, cls = stage2_batches.next()
    q = nets.net2(sil, cls)
    l2 = rotation_loss(q, q_target, cls, tables_dev, cfg.loss.rotation_eps).mean()
    nets.opt2.zero_grad(set_to_none=True)
    l2.backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_norm_(nets.stage2.parameters(), cfg.grad_clip)
    nets.opt2.step()
    loss = float(l2.detach())
    if not math.isfinite(loss):
        raise VisposeError(f"stage 2 diverged at step {step} (loss {loss})", hint="lower stage2.lr in the config")
    return loss


def train_step(
    cfg: TrainConfig,
    nets: Networks,
    step: int,
    batch: dict[str, Tensor],
    tables_dev: SymmetryTables,
    stage2_batches: Stage2Batches | None,
) -> dict[str, float]:
    """One optimisation step of stage 1 on ``batch`` and (``stage2_batches`` given: the interleaved
    schedule) of stage 2 on a bank batch; the losses."""
    for g in nets.opt.param_groups:
        g["lr"] = lr_at(cfg, cfg.lr, step)
    parts = stage1_losses(cfg, nets.net(batch), batch, tables_dev)
    nets.opt.zero_grad(set_to_none=True)
    parts["total"].backward()
    if cfg.grad_clip > 0:
        nn.utils.clip_grad_norm_(nets.model.parameters(), cfg.grad_clip)
    nets.opt.step()
    logs = {k: float(v.detach()) for k, v in parts.items()}
    if stage2_batches is not None:
        logs["stage2_rotation"] = stage2_step(cfg, nets, step, tables_dev, stage2_batches)
    if not math.isfinite(logs["total"]):
        raise VisposeError(f"training diverged at step {step} (loss {logs['total']})", hint="lower lr in the config")
    return logs


__all__ = [
    "Networks",
    "Stage2Batches",
    "init_backbone",
    "lr_at",
    "make_networks",
    "stage1_losses",
    "stage2_step",
    "train_step",
]
