"""Values of the tag files, read the same way by the tags-file reader (:mod:`vispose.tagslam.config`)
and TagSLAM's config reader (:mod:`vispose.tagslam.tagslam_config`): tag sizes, prior sigmas and
``{x, y, z}`` vectors; errors name the file and key (:mod:`vispose.keyed`)."""

from __future__ import annotations

import numpy as np

from vispose.keyed import Keyed
from vispose.typing import F64

#: Plausible tag edge lengths (metres): a 1 mm sticker to a 5 m board.
TAG_SIZE_LIMITS_M = (0.001, 5.0)


def read_tag_size(node: Keyed) -> float:
    """A tag edge length in metres, within :data:`TAG_SIZE_LIMITS_M`."""
    x = node.float(positive=True)
    lo, hi = TAG_SIZE_LIMITS_M
    if not lo <= x <= hi:
        raise node.fail(f"tag size {x} m is outside {lo}..{hi} m", "sizes are the black-border edge in metres")
    return x


def read_sigmas(node: Keyed, default: float) -> F64:
    """Prior sigmas per axis: one number, 3 numbers or ``{x, y, z}`` (absent: ``default``)."""
    if node.optional() is None:
        return np.full(3, default)
    if node.is_map:
        return np.array([node[a].float(positive=True) for a in "xyz"])
    if node.is_list:
        sigmas = node.floats(3, what="noise of 1 or 3 numbers")
        if np.any(sigmas <= 0):
            raise node.fail(f"expected positive numbers, got {node.value!r}")
        return sigmas
    return np.full(3, node.float(positive=True))


def read_xyz(node: Keyed) -> F64:
    """A vector written as ``{x, y, z}`` (absent components 0)."""
    node.expect_map()
    return np.array([node[a].float(0.0) for a in "xyz"])


def read_ambiguity(params: Keyed) -> tuple[float, float]:
    """``tagslam_parameters``' ``ambiguity_angle_threshold`` (degrees) and ``max_ambiguity_ratio``,
    TagSLAM's 60 and 0.3 (``GraphUpdater::parse``) where left out (:mod:`vispose.tagslam.flip_risk`)."""
    return (
        params["ambiguity_angle_threshold"].float(60.0, min=0.0, max=90.0),
        params["max_ambiguity_ratio"].float(0.3, min=0.0),
    )


__all__ = ["TAG_SIZE_LIMITS_M", "read_ambiguity", "read_sigmas", "read_tag_size", "read_xyz"]
