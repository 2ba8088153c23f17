"""The training configuration's keys: every key declared once, as a frozen dataclass field with
its default, the comment ``uwhandles train --print-config`` prints beside it, and its bounds or
choices (:func:`_option`); the variants and ``best_metric`` values. Reading, validating and
printing them: :mod:`uwhandles.train.config` (which re-exports these names).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

VARIANTS = (
    "baseline",
    "projective",
    "perspective",
    "baseline_direct",
    "projective_direct",
    "perspective_direct",
    "perspective_hybrid",
)
#: The paper's six (Tables I-III), without the seventh it proposes.
PAPER_VARIANTS = VARIANTS[:6]
#: Variants with a direct quaternion head (``_direct``, and ``_hybrid``: the paper's proposed method,
#: Sec. VI, whose silhouette branch only supervises stage 1 during training; no stage 2).
DIRECT_SUFFIXES = ("_direct", "_hybrid")


#: ``best_metric`` values: the validation figure ``best.pt`` is chosen by.
BEST_METRICS = ("adds_auc", "translation_5cm", "rotation_10deg", "loss")

#: Why a size or count is bounded above (the hint of its error; the limits sit well above any
#: run on one machine, 4x to 16x the paper's values, and below what would exhaust its memory).
MEMORY = "larger would not fit in memory"


def _option(
    default: Any,
    doc: str,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    why: str = MEMORY,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A config field: its default, the comment :data:`DEFAULTS_YAML` prints beside it, its
    bounds (``ge``: at least, ``gt``: above, ``le``: at most, for the reason ``why``) or its
    ``choices``, all declared once here."""
    meta = {"doc": doc, "ge": ge, "gt": gt, "le": le, "why": why if le is not None else None, "choices": choices}
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class ModelConfig:
    width: int = _option(
        64, "channels of the first VGG16 block (VGG16: 64; blocks use 1,2,4,8,8 x width)", ge=1, le=1024
    )
    fuse_channels: int = _option(256, "channels of the fused multi-scale feature map", ge=1, le=2048)
    fusion: str = _option(
        "blocks345",
        "blocks345 (blocks 3-5 fused at stride 4) | silhonet (conv4_3 + conv5_3, 1x1 each, at the input resolution)",
        choices=("blocks345", "silhonet"),
    )
    feature_dropout: float = _option(
        0.0, "dropout on the fused features (SilhoNet: 0.5)", ge=0.0, le=1.0, why="a probability"
    )
    roi_size: int = _option(32, "ROI feature grid (h = w; the paper: 64)", ge=4, le=128)
    silhouette_size: int = _option(128, "predicted silhouette (the paper: 128x128)", ge=8, le=512)
    head_channels: int = _option(128, "conv channels of the ROI heads", ge=1, le=1024)
    fc_width: int = _option(1024, "fully connected width of the translation / direct-rotation branches", ge=1, le=8192)
    dropout: float = _option(
        0.5, "dropout of the translation / direct-rotation FC layer", ge=0.0, le=1.0, why="a probability"
    )
    decoder: str = _option(
        "upsample",
        "upsample (transposed convolutions from the ROI grid to silhouette_size) | silhonet (SilhoNet's"
        " decoder: output at the ROI grid, silhouette_size = roi_size)",
        choices=("upsample", "silhonet"),
    )
    decoder_dropout: float = _option(
        0.0, "dropout inside the silhouette decoder (SilhoNet: 0.5)", ge=0.0, le=1.0, why="a probability"
    )
    roi_geometry: bool = _option(True, "give the translation branch the ROI's size and position (scale cue)")
    stage2_width: int = _option(32, "channels of the first block of the silhouette -> quaternion network", ge=1, le=512)
    norm: str = _option(
        "group",
        "backbone: group (GroupNorm after every convolution) | none (plain VGG16, SilhoNet)",
        choices=("group", "none"),
    )
    head_norm: str | None = _option(
        None,
        "every convolution after the backbone (fusion, heads, decoder, reference encoder, small stage 2):"
        " group | instance (SilhoNet) | none; null = as norm",
        choices=("group", "instance", "none"),
    )

    @property
    def effective_head_norm(self) -> str:
        """``head_norm``, or (null) the backbone's ``norm`` as every run before the key had."""
        return self.norm if self.head_norm is None else self.head_norm


@dataclass(frozen=True)
class PerspectiveConfig:
    size: int = _option(400, "virtual perspective image (the paper: 400x400)", ge=16, le=4096)
    focal: float = _option(350.0, "its focal length in pixels (the paper: 350)", gt=0.0)


def view_channels(color: bool) -> int:
    """Planes of one reference view: 3 (BGR) in colour, 1 in grey."""
    return 3 if color else 1


@dataclass(frozen=True)
class ReferencesConfig:
    views: int = _option(12, "rendered reference views per category (icosahedron vertices)", ge=1, le=500)
    size: int = _option(64, "their size in pixels", ge=16, le=1024)
    channels: int = _option(
        32,
        "reference-view feature channels (resize silhonet: per view) concatenated to the ROI features",
        ge=1,
        le=1024,
    )
    color: bool = _option(False, "render the views in colour (SilhoNet) instead of grey")
    encoder: str = _option(
        "small",
        "small (a CNN over the views stacked) | shared (through the backbone, SilhoNet)",
        choices=("small", "shared"),
    )
    resize: str = _option(
        "interpolate",
        "shared encoder: interpolate (features resized to the ROI grid, the views merged by a 1x1 convolution)"
        " | silhonet (per view: max-pooled, two 5x5 transposed convolutions to the ROI grid; views concatenated)",
        choices=("interpolate", "silhonet"),
    )

    @property
    def view_channels(self) -> int:
        """Planes of one view (:func:`view_channels`)."""
        return view_channels(self.color)

    @property
    def planes(self) -> int:
        """Planes of a category's stacked views: ``views * view_channels``."""
        return self.views * self.view_channels


@dataclass(frozen=True)
class SilhouettesConfig:
    distance: float = _option(6.0, "canonical frame: object distance in bounding radii (sets the perspective)", gt=1.0)
    random: int = _option(0, "stage 2 also trains on this many random orientations per category", ge=0, le=100_000)


@dataclass(frozen=True)
class Stage2Config:
    batch_size: int = _option(32, "perfect silhouettes per stage-2 step", ge=1, le=4096)
    lr: float = _option(1.0e-4, "", gt=0.0)
    schedule: str = _option(
        "interleaved",
        "interleaved (one stage-2 step per stage-1 step) | separate (stage 2 trained on its own first, SilhoNet)",
        choices=("interleaved", "separate"),
    )
    iterations: int | None = _option(None, "stage-2 steps with schedule separate; null = iterations", ge=1)
    arch: str = _option(
        "small", "small (a small CNN) | resnet18 (SilhoNet's second stage)", choices=("small", "resnet18")
    )
    norm: str = _option("batch", "resnet18's normalisation: batch | instance (SilhoNet)", choices=("batch", "instance"))
    global_pool: bool = _option(True, "resnet18: global average pooling (false: the last map flattened, SilhoNet)")
    fc_width: int | None = _option(
        None,
        "hidden FC layer before the quaternions (0 = none; SilhoNet: 512); null = the arch's own"
        " (small: 256, resnet18: none)",
        ge=0,
        le=8192,
    )
    dropout: float | None = _option(
        None,
        "dropout before the FC layers (SilhoNet: 0.2, keep 0.8); null = model.dropout",
        ge=0.0,
        le=1.0,
        why="a probability",
    )
    threshold: float | None = _option(
        0.3, "binarise its input at this probability (SilhoNet: 0.3); null = as is", ge=0.0
    )


@dataclass(frozen=True)
class AugmentConfig:
    hue: float = _option(1.0, "scale the hue by U(1/h, h) per training image (1 = off)", ge=1.0)
    saturation: float = _option(1.0, "scale the saturation by U(1/s, s) (SilhoNet: 1.5)", ge=1.0)
    value: float = _option(1.0, "scale the value (brightness) by U(1/v, v) (SilhoNet: 1.5)", ge=1.0)


@dataclass(frozen=True)
class LossConfig:
    offset: float = _option(1.0, "weight of the normalised-offset L1 loss", ge=0.0)
    distance: float = _option(1.0, "weight of the relative distance L1 loss", ge=0.0)
    silhouette: float = _option(1.0, "weight of the silhouette binary cross-entropy", ge=0.0)
    rotation: float = _option(1.0, "weight of the symmetry-aware log quaternion loss", ge=0.0)
    rotation_eps: float = _option(1.0e-4, "epsilon in log(eps + 1 - |<q, q_gt>|)", gt=0.0)


@dataclass(frozen=True)
class TrainConfig:
    variant: str = _option(
        "baseline",
        "baseline | projective | perspective, each optionally with _direct; perspective_hybrid",
        choices=VARIANTS,
    )
    downsample: float | None = _option(
        None,
        "image downsampling factor; null = paper (3; perspective 2)",
        ge=1.0,
        le=32.0,
        why="beyond that an image is a few pixels wide",
    )
    batch_size: int | None = _option(None, "(image, ROI) pairs per step; null = paper (2; perspective 3)", ge=1, le=256)
    iterations: int = _option(400000, "training steps (the paper: 400,000)", ge=1)
    lr: float = _option(1.0e-4, "Adam learning rate", gt=0.0)
    weight_decay: float = _option(0.0, "Adam weight decay", ge=0.0)
    lr_decay_every: int = _option(
        100000, "multiply the learning rate by lr_decay every this many steps (0 = never)", ge=0
    )
    lr_decay: float = _option(0.5, "", gt=0.0)
    grad_clip: float = _option(10.0, "gradient norm clip (0 = off)", ge=0.0)
    seed: int = _option(0, "", ge=0, le=2**31 - 1, why="the range numpy's and torch's generators take")
    num_workers: int = _option(
        2,
        "DataLoader worker processes (0 = load in the main process)",
        ge=0,
        le=64,
        why="each worker is a process; more than the cores only take memory",
    )
    cache_images: bool = _option(False, "keep decoded, downsampled images in memory (small data sets only)")
    log_every: int = _option(50, "steps between lines of metrics.jsonl", ge=1)
    val_every: int = _option(5000, "steps between validation passes (and best.pt updates)", ge=1)
    checkpoint_every: int = _option(5000, "steps between last.pt checkpoints", ge=1)
    best_metric: str = _option(
        "adds_auc",
        "best.pt by validation adds_auc (ADD-S AUC, higher) | translation_5cm (% under 5 cm, Table I)"
        " | rotation_10deg (% of R_p under 10 deg, Table II) | loss (lower)",
        choices=BEST_METRICS,
    )
    max_val_samples: int = _option(500, "ROIs used per validation pass (0 = all)", ge=0)
    roi_box: str = _option(
        "bbox",
        "ROI input: bbox (the visible pixels' box) | bbox_amodal (all projected mesh vertices, VisPose's and the paper's)",
        choices=("bbox", "bbox_amodal"),
    )
    min_visib_fract: float = _option(
        0.1, "training ROIs need at least this visible fraction", ge=0.0, le=1.0, why="a fraction"
    )
    min_roi_area: float = _option(0.0, "training ROIs' boxes need this area in px^2 (SilhoNet: 10)", ge=0.0)
    min_roi_fill: float = _option(
        0.0, "training ROIs' visible pixels (area) over the box area (SilhoNet: 0.01)", ge=0.0, le=1.0, why="a fraction"
    )
    cache_dir: str | None = _option(None, "rendered references / silhouettes cache; null = RUNDIR/cache")
    models: str | None = _option(None, "models.yaml for the categories' meshes; null = shipped models, then model_file")
    device: str = _option("auto", "auto | cpu | cuda | cuda:N")
    model: ModelConfig = field(default_factory=ModelConfig)
    perspective: PerspectiveConfig = field(default_factory=PerspectiveConfig)
    references: ReferencesConfig = field(default_factory=ReferencesConfig)
    silhouettes: SilhouettesConfig = field(default_factory=SilhouettesConfig)
    stage2: Stage2Config = field(default_factory=Stage2Config)
    loss: LossConfig = field(default_factory=LossConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    # --- derived -------------------------------------------------------------------------
    @property
    def base_variant(self) -> str:
        """``baseline`` / ``projective`` / ``perspective``."""
        return self.variant.removesuffix("_direct").removesuffix("_hybrid")

    @property
    def direct(self) -> bool:
        """True where stage 1 regresses the quaternion (``_direct``, ``_hybrid``): no stage 2."""
        return self.variant.endswith(DIRECT_SUFFIXES)

    @property
    def hybrid(self) -> bool:
        """``_hybrid``: the direct quaternion head plus the silhouette branch as an auxiliary loss."""
        return self.variant.endswith("_hybrid")

    @property
    def predicts_silhouettes(self) -> bool:
        """Whether stage 1 predicts silhouettes (every variant but ``_direct``)."""
        return not self.direct or self.hybrid

    @property
    def effective_stage2_iterations(self) -> int:
        return self.iterations if self.stage2.iterations is None else int(self.stage2.iterations)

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
        return dataclasses.asdict(self)
