"""Shipped configuration presets and ``--config`` composition.

``--config`` takes a shipped preset name (:data:`PRESETS`, the YAML files in
``uwhandles/train/presets/``) or a YAML file, and may be repeated: the sources are merged in order,
key by key inside each section, later ones overriding earlier ones, over the defaults
(``--config paper --config my_small.yaml``). Each source is checked on its own first, so an
unknown key or a bad value names the file it is in.

* ``paper``: the paper (Sec. III) and SilhoNet wherever they say something;
* ``improved``: the paper's data and schedule with our own changes to the training;
* ``cpu_small``: small throughout (stage 2 too), for trying things on a CPU (stack it on either);
* ``cpu_study``: the reduced study a CPU can finish (tiny data, a few thousand steps per variant).

docs/training.md has the table "setting | paper/SilhoNet | paper preset | improved preset | why".
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from uwhandles.train.config import TrainConfig, config_from_dict, read_config
from vispose.errors import VisposeError
from vispose.io_utils import not_a_file_error

PRESET_DIR = Path(__file__).resolve().parent / "presets"
#: The shipped presets, by name.
PRESETS = ("paper", "improved", "cpu_small", "cpu_study")


def preset_path(name: str) -> Path:
    """The YAML file of the shipped preset ``name``."""
    if name not in PRESETS:
        raise VisposeError(
            f"unknown preset {name!r}", hint=f"shipped presets: {', '.join(PRESETS)}, or give a YAML file"
        )
    return PRESET_DIR / f"{name}.yaml"


def resolve_source(source: str | Path) -> Path:
    """A ``--config`` value: an existing file, else a shipped preset's name."""
    p = Path(source)
    if p.is_file():
        return p
    if str(source) in PRESETS:
        return preset_path(str(source))
    if p.suffix in (".yaml", ".yml", ".json") or len(p.parts) > 1:
        raise not_a_file_error(p, "config file", f"or name a shipped preset: {', '.join(PRESETS)}")
    raise VisposeError(
        f"{source!r} is neither a config file nor a shipped preset", hint=f"presets: {', '.join(PRESETS)}"
    )


def config_source(text: str) -> str:
    """A ``--config`` value as the CLI records it: a shipped preset's name becomes its file (so the
    command's input checks see a real path); anything else is left for :func:`resolve_source`."""
    return str(preset_path(text)) if text in PRESETS and not Path(text).is_file() else text


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``over`` on ``base``: mappings merged key by key (recursively), anything else replaced."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def read_source(source: str | Path) -> tuple[dict[str, Any], str]:
    """The mapping of one ``--config`` source (checked on its own) and where it came from."""
    path = resolve_source(source)
    return read_config(path), str(path)  # unknown keys / bad values name this file and line


def merged_dict(
    sources: Sequence[str | Path] | str | Path | None, overrides: Mapping[str, Any] | None = None
) -> dict[str, Any]:
    """The merged mapping of ``sources`` (in order) and then ``overrides``."""
    if sources is None:
        sources = ()
    elif isinstance(sources, str | Path):
        sources = (sources,)
    data: dict[str, Any] = {}
    for src in sources:
        d, _ = read_source(src)
        data = merge(data, d)
    return merge(data, overrides or {})


def load_configs(
    sources: Sequence[str | Path] | str | Path | None, overrides: Mapping[str, Any] | None = None
) -> TrainConfig:
    """Defaults, then each source in order, then ``overrides`` (e.g. ``variant`` from the CLI)."""
    where = ", ".join(str(s) for s in ([sources] if isinstance(sources, str | Path) else sources or ()))
    return config_from_dict(merged_dict(sources, overrides), where or None)


__all__ = [
    "PRESETS",
    "config_source",
    "PRESET_DIR",
    "load_configs",
    "merge",
    "merged_dict",
    "preset_path",
    "read_source",
    "resolve_source",
]
