"""Refinement settings, results and thresholds (:mod:`vispose.project.refine`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vispose.errors import VisposeError
from vispose.typing import F64

#: Edge orientation bins of the shift search (an outline point counts edges within ~30 deg).
N_BINS = 6
#: Chamfer distances of the shift search are truncated here (pixels of the search's scale).
CHAMFER_TRUNCATE_PX = 6.0
#: A shift found by the search must lower the chamfer cost below this fraction of the start's.
SEARCH_GAIN = 0.85
#: Passes stop once a pass moved the object less than this (the outline would look the same).
RERENDER_M = 5e-4
RERENDER_RAD = math.radians(0.2)
#: Refine keeps the start pose unless the mean outline-to-edge distance drops by more than this (px).
MIN_GAIN_PX = 0.03
#: Outline-to-edge distances are truncated here (full-resolution pixels) in the scores.
SCORE_TRUNCATE_PX = 10.0


@dataclass(frozen=True)
class RefineOptions:
    """``frames``: K frames per object; ``scales``: image scales, coarse to fine; ``iterations``:
    Gauss-Newton steps per scale; ``radius_px``: matching radius at each scale (pixels of that
    scale); ``max_points``: outline points per frame and step."""

    frames: int = 8
    scales: tuple[float, ...] = (0.5, 0.5, 1.0)
    iterations: tuple[int, ...] = (3, 3, 2)
    radius_px: tuple[float, ...] = (4.0, 3.0, 3.0)
    max_points: int = 300
    max_size_px: int = 1400  # the finest level renders at most this wide (big cameras)
    search_m: float = 0.02  # first try world shifts within this many metres (0: no search)
    search_rad: float = math.radians(8.0)  # and turns within this angle
    #: a first coarse level that only moves the object (wider matching radius): a start off by
    #: centimetres is not "explained" by a wrong turn (which then sticks in a local minimum)
    shift_first: bool = True
    #: match outline points to the colour contour between object and surroundings where that
    #: decides (:mod:`vispose.project.regions`), to the nearest edge elsewhere
    regions: bool = True

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise VisposeError(f"--n-frames must be at least 1, got {self.frames}", key="--n-frames")
        if not (len(self.scales) == len(self.iterations) == len(self.radius_px)):
            raise VisposeError("scales, iterations and radius_px need one entry per level")


@dataclass(frozen=True)
class RefineResult:
    """One refined object: the new pose, what changed, and the per-frame alignment scores
    (mean outline-to-edge distance, full-resolution pixels) before and after."""

    object_id: int
    world_T_obj: F64
    start_world_T_obj: F64
    frames: tuple[str, ...]
    frame_scores_px: tuple[float, ...]
    frame_scores_before_px: tuple[float, ...]
    moved_m: float = 0.0
    turned_rad: float = 0.0
    #: the acceptance test (:mod:`vispose.project.refine.accept`): False when the fit's pose was
    #: reverted (``world_T_obj`` is then the start), ``check`` its one-line verdict
    kept: bool = True
    check: str = ""

    @property
    def score_px(self) -> float:
        return mean_finite(self.frame_scores_px)

    @property
    def score_before_px(self) -> float:
        return mean_finite(self.frame_scores_before_px)


def mean_finite(values: Sequence[float]) -> float:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else math.nan
