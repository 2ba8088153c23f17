"""Training configuration: a YAML file over documented defaults, validated into frozen dataclasses.

Every key is declared once, as a dataclass field with its default, comment and lower bound, in
:mod:`uwhandles.train.config_fields` (re-exported here); :data:`DEFAULTS_YAML` (printed by
``uwhandles train --print-config``) is made from them. A config file names only the keys it changes; an unknown
key, a wrong type or an out-of-range value is a :class:`VisposeError` naming the key.

``null`` for ``downsample`` / ``batch_size`` picks the paper's value for the variant (Sec. III-C):
images of 2448x2048 downsampled by 3 for baseline and projective, by 2 for perspective; batch
size 2 (baseline/projective) or 3 (perspective). A batch counts (image, ROI) pairs in every
variant, as SilhoNet does. The defaults are not the paper: the shipped presets are
(:mod:`uwhandles.train.presets`, ``--config paper`` / ``--config improved``).
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from uwhandles.train.config_fields import (
    BEST_METRICS,
    DIRECT_SUFFIXES,
    PAPER_VARIANTS,
    VARIANTS,
    AugmentConfig,
    LossConfig,
    ModelConfig,
    PerspectiveConfig,
    ReferencesConfig,
    SilhouettesConfig,
    Stage2Config,
    TrainConfig,
    view_channels,
)
from vispose.keyed import REQUIRED, Keyed, bound_text, load_yaml

#: The top-level keys that are sections (a nested mapping), with their dataclass.
_SECTIONS: dict[str, type] = {
    f.name: f.default_factory  # type: ignore[misc]
    for f in dataclasses.fields(TrainConfig)
    if f.default_factory is not dataclasses.MISSING and dataclasses.is_dataclass(f.default_factory)
}


def _yaml_scalar(value: Any) -> str:
    if isinstance(value, tuple):
        return "[" + ", ".join(_yaml_scalar(v) for v in value) + "]"
    if isinstance(value, float) and value != 0 and abs(value) < 1e-3:
        return f"{value:.1e}".replace("e-0", "e-")  # 1.0e-4 (YAML 1.1 needs the dot)
    return yaml.safe_dump(value, default_flow_style=True).removesuffix("\n...\n").strip()


def _limits(meta: Mapping[str, Any]) -> str:
    """A field's bounds as :data:`DEFAULTS_YAML` states them (``1..1024``, ``> 0``, ``>= 0``)."""
    ge, gt, le = meta.get("ge"), meta.get("gt"), meta.get("le")
    if le is not None:
        return f"{bound_text(ge)}..{bound_text(le)}" if ge is not None else f"<= {bound_text(le)}"
    return f"> {bound_text(gt)}" if gt is not None else (f">= {bound_text(ge)}" if ge is not None else "")


def commented_yaml(cfg: TrainConfig | None = None, title: str | None = None) -> str:
    """Every key with its value in ``cfg`` (None: the defaults) and its comment, from the
    dataclasses' fields (``uwhandles train --print-config [--config ...]``)."""
    head = title or "# uwhandles train: configuration (every key optional; these are the defaults)"
    lines = [head]

    def emit(cls: type, indent: str, values: Any) -> None:
        for f in dataclasses.fields(cls):
            if f.name in _SECTIONS and cls is TrainConfig:
                lines.append(f"{f.name}:")
                emit(_SECTIONS[f.name], indent + "  ", None if values is None else getattr(values, f.name))
                continue
            value = f.default if values is None else getattr(values, f.name)
            text = f"{indent}{f.name}: {_yaml_scalar(value)}"
            doc = "; ".join(filter(None, (f.metadata.get("doc"), _limits(f.metadata))))
            lines.append(f"{text:<24}  # {doc}" if doc else text)

    emit(TrainConfig, "", cfg)
    return "\n".join(lines) + "\n"


#: The defaults as a commented YAML file (``uwhandles train --print-config``), made from the
#: dataclasses, so that the two cannot differ.
DEFAULTS_YAML = commented_yaml()


def _field_value(view: Keyed, f: dataclasses.Field[Any]) -> Any:
    """The value of one key, checked against its field's type (from the annotation string),
    choices and bounds (``null`` only where the type allows ``None``); ints become floats."""
    annotation = str(f.type)
    default = None if "None" in annotation else REQUIRED
    base = annotation.replace(" | None", "").strip()
    meta = f.metadata
    if base == "bool":
        return view.bool(default)
    if base == "str":
        return view.str(default, choices=meta.get("choices"))
    ge, gt, le = meta.get("ge"), meta.get("gt"), meta.get("le")
    getter = view.int if base == "int" else view.float
    if getter(default) is None:  # the type first: the bounds' reason belongs to range errors only
        return None
    if base == "int":
        return view.int(min=ge, max=le, hint=meta.get("why"))
    x = view.float(min=ge, max=le, positive=gt == 0, hint=meta.get("why"))
    if gt and x <= gt:  # gt 0 is ``positive`` above
        raise view.fail(f"expected a number > {bound_text(gt)}, got {view.value!r}")
    return x


def _build(cls: type, doc: Keyed, top: bool) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    doc.only(fields)
    kwargs: dict[str, Any] = {}
    for name in doc.value:
        view = doc[name]
        if top and name in _SECTIONS:
            kwargs[name] = _build(_SECTIONS[name], view.expect_map(), False)
        else:
            kwargs[name] = _field_value(view, fields[name])
    return cls(**kwargs)


def _check_combinations(cfg: TrainConfig, doc: Keyed) -> None:
    """The checks across keys (each names the key it blames)."""
    model = doc["model"]
    if cfg.stage2.threshold is not None and cfg.stage2.threshold >= 1.0:
        raise doc["stage2"]["threshold"].fail(f"expected a number >= 0 and < 1, got {cfg.stage2.threshold!r}")
    if cfg.model.silhouette_size % 4 or cfg.model.roi_size % 4:
        raise model.fail("roi_size and silhouette_size must be multiples of 4")
    if cfg.model.decoder == "silhonet" and cfg.model.silhouette_size != cfg.model.roi_size:
        raise model["silhouette_size"].fail(
            f"decoder silhonet outputs at the ROI grid: silhouette_size ({cfg.model.silhouette_size}) must equal"
            f" roi_size ({cfg.model.roi_size})"
        )
    if cfg.stage2.arch == "resnet18" and cfg.stage2.norm == "instance" and cfg.model.silhouette_size < 64:
        raise model["silhouette_size"].fail(
            f"stage2 resnet18 with instance norm needs silhouette_size >= 64, got {cfg.model.silhouette_size}",
            "its last block would be 1x1, where InstanceNorm is undefined; or stage2.norm: batch",
        )
    if cfg.references.encoder == "shared" and cfg.references.resize == "silhonet" and cfg.model.roi_size < 12:
        raise model["roi_size"].fail(
            f"references.resize silhonet needs roi_size >= 12 (two 5x5 transposed convolutions), got {cfg.model.roi_size}"
        )
    if cfg.model.silhouette_size < cfg.model.roi_size:
        raise model["silhouette_size"].fail(
            f"silhouette_size ({cfg.model.silhouette_size}) must be at least roi_size ({cfg.model.roi_size})"
        )
    if not (cfg.device in ("auto", "cpu", "cuda") or cfg.device.startswith("cuda:")):
        raise doc["device"].fail(f"unknown device {cfg.device!r}", "auto, cpu, cuda or cuda:N")


def config_from_keyed(doc: Keyed) -> TrainConfig:
    """Validate a config document (missing keys take their defaults); errors read
    ``FILE:LINE: KEY: problem (fix)`` (:mod:`vispose.keyed`)."""
    if doc.value is None:
        doc = Keyed({}, doc.path)
    if not isinstance(doc.value, dict):
        raise doc.fail("a training config must be a YAML mapping")
    cfg: TrainConfig = _build(TrainConfig, doc, True)
    _check_combinations(cfg, doc)
    return cfg


def config_from_dict(data: dict[str, Any] | None, where: str | None = None) -> TrainConfig:
    """Validate a parsed config mapping (``where`` names it in errors)."""
    return config_from_keyed(Keyed(data, where))


def read_config(path: str | Path) -> dict[str, Any]:
    """The mapping of one config file, checked on its own (so that its errors name its lines)."""
    doc = load_yaml(path, "training config")
    config_from_keyed(doc)
    return copy.deepcopy(doc.value or {})


def load_config(path: str | Path | None, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Defaults, then the YAML file at ``path`` (if any), then ``overrides`` (e.g. ``variant`` from the CLI)."""
    data = read_config(path) if path is not None else {}
    for k, v in (overrides or {}).items():
        data[k] = v
    return config_from_dict(data, None if path is None else str(path))


def config_to_yaml(cfg: TrainConfig) -> str:
    return yaml.safe_dump(cfg.to_dict(), sort_keys=False)


def default_config_dict() -> dict[str, Any]:
    """The parsed :data:`DEFAULTS_YAML` (made from the dataclass defaults; a test reads it back)."""
    return yaml.safe_load(DEFAULTS_YAML)


__all__ = [
    "BEST_METRICS",
    "DEFAULTS_YAML",
    "DIRECT_SUFFIXES",
    "PAPER_VARIANTS",
    "AugmentConfig",
    "VARIANTS",
    "LossConfig",
    "ModelConfig",
    "PerspectiveConfig",
    "ReferencesConfig",
    "SilhouettesConfig",
    "Stage2Config",
    "TrainConfig",
    "config_from_dict",
    "config_from_keyed",
    "commented_yaml",
    "config_to_yaml",
    "default_config_dict",
    "view_channels",
    "load_config",
    "read_config",
]
