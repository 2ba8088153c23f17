"""Locate the shipped shaders and models, from a source checkout, an editable install or a wheel.

In a wheel they are installed inside the package (``vispose/shaders``, ``vispose/assets``); in a
checkout they sit at the repository's top level (``shaders/``, ``assets/``).
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

from vispose.errors import VisposeError

_PKG = Path(__file__).resolve().parent


def _find(name: str) -> Path:
    for candidate in (_PKG / name, _PKG.parent / name):
        if candidate.is_dir():
            return candidate
    raise VisposeError(
        f"the installed package has no {name}/ folder",
        path=str(_PKG),
        hint="reinstall vispose (pip install .)",
    )


@cache
def shaders_dir() -> Path:
    """Folder holding the ``.glsl`` files."""
    return _find("shaders")


@cache
def assets_dir() -> Path:
    """Folder holding ``models/`` (the handle models and ``models.yaml``)."""
    return _find("assets")


def shader_source(name: str) -> str:
    """Text of ``shaders/<name>`` (name with or without the ``.glsl`` ending)."""
    fname = name if name.endswith(".glsl") else name + ".glsl"
    path = shaders_dir() / fname
    if not path.is_file():
        raise VisposeError("shader not found", path=str(path), hint="reinstall vispose")
    return path.read_text(encoding="utf-8")


def default_models_registry() -> Path:
    """``assets/models/models.yaml``: the registry of the shipped handle models."""
    return assets_dir() / "models" / "models.yaml"
