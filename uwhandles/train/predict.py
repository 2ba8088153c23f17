"""Inference: networks from a checkpoint, ROI outputs, and camera-frame poses.

The network predicts, per ROI, the normalised offset of the object centre in the ROI frame,
the distance along its ray, and the apparent orientation ``R_p``. The centre ray comes from the
offset through the fisheye model (image frame) or the inverse gnomonic projection (tangent
frame), ``t = distance * ray``, and the camera-frame orientation is recovered with the
*predicted* translation, ``R = R_adj(t)^T R_p`` (Sec. III-A,
:func:`vispose.spherical.rotation_from_apparent`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from uwhandles.train.batches import Collate, RoiDataset, group_items, to_device
from uwhandles.train.checkpoint import load_checkpoint
from uwhandles.train.config import TrainConfig, config_from_dict
from uwhandles.train.data import CategoryTable, RoiSet, load_roi_set
from uwhandles.train.losses import silhouette_loss
from uwhandles.train.model import SilhoNetFisheye
from uwhandles.train.roi import rays_from_offsets
from uwhandles.train.stage2net import SilhouetteToQuaternion
from vispose import spherical
from vispose.errors import VisposeError
from vispose.io_utils import load_json, save_json
from vispose.progress import progress, say
from vispose.transforms import T_to_pose7, make_T, quat_to_matrix
from vispose.typing import F64


def build_networks(
    cfg: TrainConfig, n_classes: int, references_u8: torch.Tensor, distance_scale: float
) -> tuple[SilhoNetFisheye, SilhouetteToQuaternion | None]:
    """Stage 1 for ``cfg.variant`` and, unless ``_direct`` or ``_hybrid``, the stage-2 network."""
    model = SilhoNetFisheye(cfg, n_classes, references_u8.float() / 255.0, distance_scale)
    stage2 = None
    s2 = cfg.stage2
    if not cfg.direct:
        stage2 = SilhouetteToQuaternion(
            cfg.model.stage2_width,
            n_classes,
            cfg.model.dropout if s2.dropout is None else s2.dropout,
            arch=s2.arch,
            threshold=s2.threshold,
            norm=s2.norm if s2.arch == "resnet18" else cfg.model.effective_head_norm,
            fc_width=s2.fc_width,
            global_pool=s2.global_pool,
            size=cfg.model.silhouette_size,
        )
    return model, stage2


@dataclass
class LoadedModel:
    """A trained network pair from a checkpoint."""

    cfg: TrainConfig
    categories: CategoryTable
    model: SilhoNetFisheye
    stage2: SilhouetteToQuaternion | None
    step: int
    path: Path


def load_trained(path: str | Path, device: torch.device | str = "cpu") -> LoadedModel:
    """Networks of the checkpoint ``path`` (a corrupt or foreign file is a :class:`VisposeError`)."""
    data = load_checkpoint(path)
    try:
        cfg = config_from_dict(data["config"], where=str(path))
        cats = CategoryTable.from_dict(data["categories"])
        model, stage2 = build_networks(cfg, len(cats), data["references"], float(data["distance_scale"]))
        model.load_state_dict(data["model"])
        if stage2 is not None:
            stage2.load_state_dict(data["stage2"])
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise VisposeError(
            f"checkpoint does not match its networks ({str(exc).splitlines()[0][:160]})", path=path
        ) from None
    model.to(device).eval()
    if stage2 is not None:
        stage2.to(device).eval()
    return LoadedModel(cfg, cats, model, stage2, int(data["step"]), Path(path))


def _loader(
    roiset: RoiSet, cfg: TrainConfig, batch_size: int, silhouettes: NDArray[np.uint8] | None, workers: int
) -> torch.utils.data.DataLoader:
    items = group_items(roiset, per_roi=True)  # (image, ROI) pairs; Collate stacks each image once
    ds = RoiDataset(roiset, items, silhouettes)
    return torch.utils.data.DataLoader(
        ds, batch_size=batch_size, shuffle=False, num_workers=workers, collate_fn=Collate(roiset)
    )


@torch.no_grad()
def infer(
    model: SilhoNetFisheye,
    stage2: SilhouetteToQuaternion | None,
    roiset: RoiSet,
    cfg: TrainConfig,
    device: torch.device,
    *,
    batch_size: int | None = None,
    silhouettes: NDArray[np.uint8] | None = None,
    workers: int = 0,
    desc: str = "predicting",
) -> dict[str, F64]:
    """Network outputs over ``roiset`` in its order: ``offset (N, 2)``, ``distance (N,)``,
    ``q_apparent (N, 4)``, ``offset_raw (N, 2)`` (before clipping, what the offset loss reads), and
    with ``silhouettes`` targets ``silhouette_bce (N,)``."""
    was = model.training, stage2.training if stage2 is not None else False
    model.eval()
    if stage2 is not None:
        stage2.eval()
    n = len(roiset)
    out = {
        "offset": np.zeros((n, 2)),
        "offset_raw": np.zeros((n, 2)),
        "distance": np.zeros(n),
        "q_apparent": np.zeros((n, 4)),
    }
    if silhouettes is not None and model.with_silhouette:
        out["silhouette_bce"] = np.zeros(n)
    bs = batch_size or cfg.effective_batch_size
    loader = _loader(roiset, cfg, bs, silhouettes, workers)
    for cpu_batch in progress(loader, desc=desc, total=len(loader), unit="batch"):
        batch = to_device(cpu_batch, device)
        res = model(batch)
        if "quat" in res:
            q = res["quat"]
        else:
            assert stage2 is not None
            q = stage2(torch.sigmoid(res["silhouette_logits"]), batch["class_index"])
        idx = cpu_batch["roi_index"].numpy()
        if "silhouette_bce" in out:
            out["silhouette_bce"][idx] = silhouette_loss(res["silhouette_logits"], batch["silhouette"]).cpu().numpy()
        out["offset"][idx] = res["offset"].double().cpu().numpy()
        out["offset_raw"][idx] = res["offset_raw"].double().cpu().numpy()
        out["distance"][idx] = res["distance"].double().cpu().numpy()
        out["q_apparent"][idx] = q.double().cpu().numpy()
    model.train(was[0])
    if stage2 is not None:
        stage2.train(was[1])
    return out


def poses_from_outputs(roiset: RoiSet, offset: F64, distance: F64, q_apparent: F64) -> tuple[F64, F64]:
    """Camera-frame ``R (N, 3, 3)`` and ``t (N, 3)`` from network outputs (see the module docstring)."""
    n = len(roiset)
    t = np.zeros((n, 3))
    for ci, cam in enumerate(roiset.net_cameras):
        sel = np.nonzero(roiset.image_camera[roiset.image_row] == ci)[0]
        if sel.size:
            rays = rays_from_offsets(roiset.kind, offset[sel], roiset.frames(sel), cam)
            t[sel] = rays * distance[sel, None]
    R_p = quat_to_matrix(q_apparent) if n else np.zeros((0, 3, 3))
    R = np.stack([spherical.rotation_from_apparent(R_p[i], t[i]) for i in range(n)]) if n else np.zeros((0, 3, 3))
    return R, t


def predictions_list(roiset: RoiSet, R: F64, t: F64) -> list[dict[str, Any]]:
    """The toolkit's prediction entries (``image_id, category_id, pose, score, annotation_id``)."""
    out = []
    for i in range(len(roiset)):
        entry: dict[str, Any] = {
            "image_id": int(roiset.image_ids[roiset.image_row[i]]),
            "category_id": int(roiset.categories.ids[roiset.class_index[i]]),
            "pose": [float(v) for v in T_to_pose7(make_T(R[i], t[i]))],
            "score": float(roiset.scores[i]),
        }
        if roiset.ann_ids[i] >= 0:
            entry["annotation_id"] = int(roiset.ann_ids[i])
        out.append(entry)
    return out


def resolve_device(spec: str) -> torch.device:
    """``auto`` (CUDA when available), ``cpu``, ``cuda`` or ``cuda:N``; an absent GPU is an error."""
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if spec.startswith("cuda") and not torch.cuda.is_available():
        raise VisposeError(f"device {spec!r} asked for, but torch sees no CUDA GPU", hint="use --device cpu")
    return torch.device(spec)


def predict_file(
    checkpoint: str | Path,
    annotations: str | Path,
    images_dir: str | Path,
    out_path: str | Path,
    *,
    rois: str | Path | None = None,
    device: str = "auto",
    batch_size: int | None = None,
    workers: int = 0,
) -> list[dict[str, Any]]:
    """``uwhandles predict``: poses for every (ground-truth or ``rois``) ROI of ``annotations``, written to ``out_path``."""
    dev = resolve_device(device)
    lm = load_trained(checkpoint, dev)
    roi_list = None
    if rois is not None:
        roi_list = load_json(rois, "ROI file")
        if isinstance(roi_list, dict):
            roi_list = roi_list.get("annotations")
        if not isinstance(roi_list, list):
            raise VisposeError("a ROI file is a JSON list of {image_id, category_id, bbox, score}", path=rois)
    left_out: Counter[str] = Counter()
    roiset = load_roi_set(
        annotations,
        images_dir,
        downsample=lm.cfg.effective_downsample,
        base_variant=lm.cfg.base_variant,
        roi_box=lm.cfg.roi_box,
        categories=lm.categories,
        require_poses=False,
        rois=roi_list,
        left_out=left_out,
    )
    if left_out:  # the evaluation skips ignored annotations too (uwhandles.metrics.evaluate)
        reasons = ", ".join(f"{n} {why}" for why, n in sorted(left_out.items()))
        say(f"{annotations}: {sum(left_out.values())} annotations not predicted ({reasons})")
    outs = infer(lm.model, lm.stage2, roiset, lm.cfg, dev, batch_size=batch_size, workers=workers)
    R, t = poses_from_outputs(roiset, outs["offset"], outs["distance"], outs["q_apparent"])
    preds = predictions_list(roiset, R, t)
    save_json(out_path, preds)
    return preds


__all__ = [
    "LoadedModel",
    "build_networks",
    "infer",
    "load_trained",
    "poses_from_outputs",
    "predict_file",
    "predictions_list",
    "resolve_device",
]
