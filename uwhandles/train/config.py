"""Training configuration: a YAML file over documented defaults, validated into frozen dataclasses.

Every key and its default is listed in :data:`DEFAULTS_YAML` (also printed by
``uwhandles train --print-config``). A config file names only the keys it changes; an unknown
key, a wrong type or an out-of-range value is a :class:`VisposeError` naming the key.

``null`` for ``downsample`` / ``batch_size`` picks the paper's value for the variant (Sec. III-C):
images of 2448x2048 downsampled by 3 for baseline and projective, by 2 for perspective; batch
size 2 images for baseline/projective, 3 ROIs (virtual images) for perspective.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from vispose.errors import VisposeError
from vispose.io_utils import load_yaml

VARIANTS = ("baseline", "projective", "perspective", "baseline_direct", "projective_direct", "perspective_direct")

DEFAULTS_YAML = """\
# uwhandles train: configuration (every key optional; these are the defaults)
variant: baseline         # baseline | projective | perspective, each optionally with _direct
downsample: null          # image downsampling factor; null = paper (3; perspective 2)
batch_size: null          # images per step (perspective: ROIs per step); null = paper (2; perspective 3)
iterations: 400000        # training steps (the paper: 400,000)
lr: 1.0e-4                # Adam learning rate
weight_decay: 0.0         # Adam weight decay
lr_decay_every: 100000    # multiply the learning rate by lr_decay every this many steps (0 = never)
lr_decay: 0.5
grad_clip: 10.0           # gradient norm clip (0 = off)
seed: 0
num_workers: 2            # DataLoader worker processes (0 = load in the main process)
cache_images: false       # keep decoded, downsampled images in memory (small data sets only)
log_every: 50             # steps between lines of metrics.jsonl
val_every: 5000           # steps between validation passes (and best.pt updates)
checkpoint_every: 5000    # steps between last.pt checkpoints
max_val_samples: 500      # ROIs used per validation pass (0 = all)
roi_box: bbox             # ROI input: bbox (visible pixels, as the paper) | bbox_amodal
min_visib_fract: 0.1      # training ROIs need at least this visible fraction
cache_dir: null           # rendered references / silhouettes cache; null = RUNDIR/cache
models: null              # models.yaml for the categories' meshes; null = shipped models, then model_file
device: auto              # auto | cpu | cuda | cuda:N
model:
  width: 64               # channels of the first VGG16 block (VGG16: 64; blocks use 1,2,4,8,8 x width)
  fuse_channels: 256      # channels of the fused multi-scale feature map (stride 4)
  roi_size: 32            # ROI feature grid (h = w)
  silhouette_size: 128    # predicted silhouette (the paper: 128x128)
  head_channels: 128      # conv channels of the ROI heads
  fc_width: 1024          # fully connected width of the translation / direct-rotation branches
  dropout: 0.5
  roi_geometry: true      # give the translation branch the ROI's size and position (scale cue)
  stage2_width: 32        # channels of the first block of the silhouette -> quaternion network
perspective:
  size: 400               # virtual perspective image (the paper: 400x400)
  focal: 350.0            # its focal length in pixels (the paper: 350)
references:
  views: 12               # rendered reference views per category (icosahedron vertices)
  size: 64                # their size in pixels
  channels: 32            # reference-view feature channels concatenated to the ROI features
silhouettes:
  bank_size: 2000         # perfect rendered silhouettes per category for the second stage
  distance_range: [3.0, 12.0]  # render distance range in object diameters
  render_size: 256        # render resolution before cropping to the silhouette's box
stage2:
  batch_size: 32          # rendered silhouettes per step (one stage-2 step per training step)
  lr: 1.0e-4
loss:
  offset: 1.0             # weight of the normalised-offset L1 loss
  distance: 1.0           # weight of the relative distance L1 loss
  silhouette: 1.0         # weight of the silhouette binary cross-entropy
  rotation: 1.0           # weight of the symmetry-aware log quaternion loss
  rotation_eps: 1.0e-4    # epsilon in log(eps + 1 - |<q, q_gt>|)
"""


@dataclass(frozen=True)
class ModelConfig:
    width: int = 64
    fuse_channels: int = 256
    roi_size: int = 32
    silhouette_size: int = 128
    head_channels: int = 128
    fc_width: int = 1024
    dropout: float = 0.5
    roi_geometry: bool = True
    stage2_width: int = 32


@dataclass(frozen=True)
class PerspectiveConfig:
    size: int = 400
    focal: float = 350.0


@dataclass(frozen=True)
class ReferencesConfig:
    views: int = 12
    size: int = 64
    channels: int = 32


@dataclass(frozen=True)
class SilhouettesConfig:
    bank_size: int = 2000
    distance_range: tuple[float, float] = (3.0, 12.0)
    render_size: int = 256


@dataclass(frozen=True)
class Stage2Config:
    batch_size: int = 32
    lr: float = 1.0e-4


@dataclass(frozen=True)
class LossConfig:
    offset: float = 1.0
    distance: float = 1.0
    silhouette: float = 1.0
    rotation: float = 1.0
    rotation_eps: float = 1.0e-4


@dataclass(frozen=True)
class TrainConfig:
    variant: str = "baseline"
    downsample: float | None = None
    batch_size: int | None = None
    iterations: int = 400000
    lr: float = 1.0e-4
    weight_decay: float = 0.0
    lr_decay_every: int = 100000
    lr_decay: float = 0.5
    grad_clip: float = 10.0
    seed: int = 0
    num_workers: int = 2
    cache_images: bool = False
    log_every: int = 50
    val_every: int = 5000
    checkpoint_every: int = 5000
    max_val_samples: int = 500
    roi_box: str = "bbox"
    min_visib_fract: float = 0.1
    cache_dir: str | None = None
    models: str | None = None
    device: str = "auto"
    model: ModelConfig = field(default_factory=ModelConfig)
    perspective: PerspectiveConfig = field(default_factory=PerspectiveConfig)
    references: ReferencesConfig = field(default_factory=ReferencesConfig)
    silhouettes: SilhouettesConfig = field(default_factory=SilhouettesConfig)
    stage2: Stage2Config = field(default_factory=Stage2Config)
    loss: LossConfig = field(default_factory=LossConfig)

    # --- derived -------------------------------------------------------------------------
    @property
    def base_variant(self) -> str:
        """``baseline`` / ``projective`` / ``perspective``."""
        return self.variant.removesuffix("_direct")

    @property
    def direct(self) -> bool:
        """True for the ``_direct`` variants (quaternion head instead of silhouette + stage 2)."""
        return self.variant.endswith("_direct")

    @property
    def effective_downsample(self) -> float:
        if self.downsample is not None:
            return float(self.downsample)
        return 2.0 if self.base_variant == "perspective" else 3.0

    @property
    def effective_batch_size(self) -> int:
        if self.batch_size is not None:
            return int(self.batch_size)
        return 3 if self.base_variant == "perspective" else 2

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["silhouettes"]["distance_range"] = list(self.silhouettes.distance_range)
        return d


_SECTIONS: dict[str, type] = {
    "model": ModelConfig,
    "perspective": PerspectiveConfig,
    "references": ReferencesConfig,
    "silhouettes": SilhouettesConfig,
    "stage2": Stage2Config,
    "loss": LossConfig,
}

# (minimum, strictly-greater) per numeric key; keys absent here only need the right type
_RANGES: dict[str, tuple[float, bool]] = {
    "downsample": (1.0, False),
    "batch_size": (1, False),
    "iterations": (1, False),
    "lr": (0.0, True),
    "weight_decay": (0.0, False),
    "lr_decay_every": (0, False),
    "lr_decay": (0.0, True),
    "grad_clip": (0.0, False),
    "num_workers": (0, False),
    "log_every": (1, False),
    "val_every": (1, False),
    "checkpoint_every": (1, False),
    "max_val_samples": (0, False),
    "min_visib_fract": (0.0, False),
    "model.width": (1, False),
    "model.fuse_channels": (1, False),
    "model.roi_size": (4, False),
    "model.silhouette_size": (8, False),
    "model.head_channels": (1, False),
    "model.fc_width": (1, False),
    "model.dropout": (0.0, False),
    "model.stage2_width": (1, False),
    "perspective.size": (16, False),
    "perspective.focal": (0.0, True),
    "references.views": (1, False),
    "references.size": (16, False),
    "references.channels": (1, False),
    "silhouettes.bank_size": (1, False),
    "silhouettes.render_size": (32, False),
    "stage2.batch_size": (1, False),
    "stage2.lr": (0.0, True),
    "loss.offset": (0.0, False),
    "loss.distance": (0.0, False),
    "loss.silhouette": (0.0, False),
    "loss.rotation": (0.0, False),
    "loss.rotation_eps": (0.0, True),
}


def _coerce(value: Any, default: Any, annotation: str, key: str, where: str | None) -> Any:
    """Check ``value`` against the field's type (from its annotation string) and coerce ints to floats."""
    optional = "None" in annotation
    if value is None:
        if optional:
            return None
        raise VisposeError("must not be null", path=where, key=key, hint=f"default: {default!r}")
    base = annotation.replace(" | None", "").strip()
    if base == "bool":
        if not isinstance(value, bool):
            raise VisposeError(f"must be true or false, got {value!r}", path=where, key=key)
        return value
    if base == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise VisposeError(f"must be an integer, got {value!r}", path=where, key=key)
        out: Any = int(value)
    elif base == "float":
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise VisposeError(f"must be a number, got {value!r}", path=where, key=key)
        out = float(value)
    elif base == "str":
        if not isinstance(value, str):
            raise VisposeError(f"must be a string, got {value!r}", path=where, key=key)
        out = value
    elif base.startswith("tuple[float, float]"):
        ok = isinstance(value, list | tuple) and len(value) == 2
        ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        if not ok or not (0 < value[0] <= value[1]):
            raise VisposeError(
                f"must be two numbers [low, high] with 0 < low <= high, got {value!r}", path=where, key=key
            )
        return (float(value[0]), float(value[1]))
    else:  # pragma: no cover - every field type is handled above
        raise AssertionError(annotation)
    if key in _RANGES:
        lo, strict = _RANGES[key]
        if out < lo or (strict and out == lo):
            raise VisposeError(f"must be {'>' if strict else '>='} {lo}, got {out!r}", path=where, key=key)
    return out


def _build(cls: type, data: dict[str, Any], prefix: str, where: str | None) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in set(data) - set(fields))
    if unknown:
        raise VisposeError(
            f"unknown key {unknown[0]!r}",
            path=where,
            key=prefix + unknown[0],
            hint=f"known keys: {', '.join(fields)}",
        )
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        f = fields[name]
        key = prefix + name
        if name in _SECTIONS and prefix == "":
            if not isinstance(value, dict):
                raise VisposeError("must be a mapping", path=where, key=key)
            kwargs[name] = _build(_SECTIONS[name], value, key + ".", where)
        else:
            default = f.default if f.default is not dataclasses.MISSING else None
            kwargs[name] = _coerce(value, default, str(f.type), key, where)
    return cls(**kwargs)


def config_from_dict(data: dict[str, Any] | None, where: str | None = None) -> TrainConfig:
    """Validate a parsed config mapping (missing keys take their defaults)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise VisposeError("a training config must be a YAML mapping", path=where)
    cfg: TrainConfig = _build(TrainConfig, data, "", where)
    if cfg.variant not in VARIANTS:
        raise VisposeError(
            f"unknown variant {cfg.variant!r}", path=where, key="variant", hint=f"use one of {', '.join(VARIANTS)}"
        )
    if cfg.roi_box not in ("bbox", "bbox_amodal"):
        raise VisposeError(
            f"unknown roi_box {cfg.roi_box!r}", path=where, key="roi_box", hint="use bbox or bbox_amodal"
        )
    if cfg.model.silhouette_size % 4 or cfg.model.roi_size % 4:
        raise VisposeError("roi_size and silhouette_size must be multiples of 4", path=where, key="model")
    if cfg.model.silhouette_size < cfg.model.roi_size:
        raise VisposeError("silhouette_size must be at least roi_size", path=where, key="model.silhouette_size")
    if not (cfg.device in ("auto", "cpu", "cuda") or cfg.device.startswith("cuda:")):
        raise VisposeError(f"unknown device {cfg.device!r}", path=where, key="device", hint="auto, cpu, cuda or cuda:N")
    return cfg


def load_config(path: str | Path | None, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Defaults, then the YAML file at ``path`` (if any), then ``overrides`` (e.g. ``variant`` from the CLI)."""
    data: dict[str, Any] = {}
    where = None
    if path is not None:
        where = str(path)
        loaded = load_yaml(path, "training config")
        if loaded is not None and not isinstance(loaded, dict):
            raise VisposeError("a training config must be a YAML mapping", path=path)
        data = copy.deepcopy(loaded or {})
    for k, v in (overrides or {}).items():
        data[k] = v
    return config_from_dict(data, where)


def config_to_yaml(cfg: TrainConfig) -> str:
    return yaml.safe_dump(cfg.to_dict(), sort_keys=False)


def default_config_dict() -> dict[str, Any]:
    """The parsed :data:`DEFAULTS_YAML` (kept equal to the dataclass defaults by a test)."""
    return yaml.safe_load(DEFAULTS_YAML)


__all__ = [
    "DEFAULTS_YAML",
    "VARIANTS",
    "LossConfig",
    "ModelConfig",
    "PerspectiveConfig",
    "ReferencesConfig",
    "SilhouettesConfig",
    "Stage2Config",
    "TrainConfig",
    "config_from_dict",
    "config_to_yaml",
    "default_config_dict",
    "load_config",
]
