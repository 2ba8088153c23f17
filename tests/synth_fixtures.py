"""Shared helpers of the synthetic-data tests (imported explicitly by tests/test_synth_*.py)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from uwhandles.synth.scene import build_scene

#: Model base heights (the lowest model-frame y of each shipped handle), so scene tests need no meshes.
BASE_Y = {"umichhandle": -0.2, "soihandle": -0.0815, "whoihandle": -0.196}


def small_scene(seed: int = 0):
    """A quickly built scene (small texture, coarse grid)."""
    return build_scene(np.random.default_rng([seed, 1]), BASE_Y, texture_size=256, terrain_cells=80, n_rocks=20)


def tree_hashes(root: Path) -> dict[str, str]:
    """SHA-256 of every file below ``root`` by relative path."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }
