"""Presets of the synthetic UWHandles generator and the validated generation settings.

========== ======== ======= ============================================================
preset      frames   scale   use
========== ======== ======= ============================================================
tiny           30     0.25   tests of every later stage (fast, 612 x 512)
demo           90     0.5    ``uwhandles demo`` (1224 x 1024)
uwhandles     700     1.0    a sequence as long as the paper's, full 2448 x 2048
========== ======== ======= ============================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from uwhandles.synth.scene import MAX_OCCLUDERS_PER_HANDLE, OCCLUDERS_PER_HANDLE
from vispose.camera import KannalaBrandt
from vispose.errors import VisposeError


@dataclass(frozen=True)
class Preset:
    """Defaults of one preset (every field can be overridden where :func:`resolve_settings` says).

    ``texture_size``: texels across the square seafloor texture; ``terrain_cells``: height-field
    grid cells across the terrain; ``exposure_s``: shutter time for motion blur (0 = none).
    """

    name: str
    frames: int
    scale: float
    texture_size: int
    terrain_cells: int
    exposure_s: float
    n_rocks: int
    description: str


#: The real UWHandles fisheye calibration (FLIR BFLY-PGE-50S5C-C, Fujinon FE185C086HA-1, 185 deg):
#: the camera every preset renders with (scaled by the preset's ``scale``) unless one is given.
UWHANDLES_CAMERA = KannalaBrandt.create(
    2448,
    2048,
    774.6627461537468,
    774.1214804539792,
    1267.7055513150954,
    1022.3025892365833,
    k=(0.022682618925693204, -0.013448370474255832, 0.012960982396480837, -0.004177874023139853),
    max_angle=math.radians(92.5),
)

PRESETS: dict[str, Preset] = {
    "tiny": Preset("tiny", 30, 0.25, 1024, 64, 0.0, 60, "~30 frames at scale 0.25, for tests"),
    "demo": Preset("demo", 90, 0.5, 2048, 112, 0.0, 90, "~90 frames at scale 0.5, for uwhandles demo"),
    "uwhandles": Preset("uwhandles", 700, 1.0, 2048, 144, 0.0, 120, "~700 frames at full resolution"),
}

#: Frame rate of the real recordings (the paper: full 5 MP images at 3 Hz).
FRAME_RATE_HZ = 3.0
MAX_FRAMES = 100_000


@dataclass(frozen=True)
class SynthSettings:
    """Everything that determines a generated sequence (two equal settings give equal files)."""

    preset: str
    frames: int
    seed: int
    scale: float
    turbidity: float
    exposure_s: float
    texture_size: int
    terrain_cells: int
    n_rocks: int
    frame_rate_hz: float = FRAME_RATE_HZ
    occluders_per_handle: int = OCCLUDERS_PER_HANDLE

    def to_dict(self) -> dict[str, object]:
        return {
            "preset": self.preset,
            "frames": self.frames,
            "seed": self.seed,
            "scale": self.scale,
            "turbidity": self.turbidity,
            "exposure_s": self.exposure_s,
            "texture_size": self.texture_size,
            "terrain_cells": self.terrain_cells,
            "n_rocks": self.n_rocks,
            "frame_rate_hz": self.frame_rate_hz,
            "occluders_per_handle": self.occluders_per_handle,
        }


def _number(value: object, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise VisposeError(f"{key} must be a number, got {value!r}", key=key)
    v = float(value)
    if not math.isfinite(v):
        raise VisposeError(f"{key} must be finite, got {value!r}", key=key)
    return v


def resolve_settings(
    preset: str = "tiny",
    frames: int | None = None,
    seed: int = 0,
    scale: float | None = None,
    turbidity: float = 1.0,
    motion_blur: float | None = None,
    occluders: int = OCCLUDERS_PER_HANDLE,
) -> SynthSettings:
    """Check the user's arguments and merge them over the preset's defaults.

    ``motion_blur`` is the exposure time in seconds (0 = off; ``None`` = the preset's);
    ``occluders``: mount panels and boulders beside each handle (0 = none; every preset has
    :data:`uwhandles.synth.scene.OCCLUDERS_PER_HANDLE`).
    Raises :class:`VisposeError` naming the bad argument.
    """
    if preset not in PRESETS:
        raise VisposeError(f"unknown preset {preset!r}", key="preset", hint="use one of " + ", ".join(PRESETS))
    p = PRESETS[preset]
    if frames is None:
        n = p.frames
    else:
        if isinstance(frames, bool) or not isinstance(frames, int):
            raise VisposeError(f"frames must be a whole number, got {frames!r}", key="frames")
        if frames <= 0:
            raise VisposeError(f"frames must be at least 1, got {frames}", key="frames", hint="e.g. --frames 30")
        if frames > MAX_FRAMES:
            raise VisposeError(f"frames must be at most {MAX_FRAMES}, got {frames}", key="frames")
        n = frames
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0 or seed >= 2**63:
        raise VisposeError(f"seed must be a non-negative whole number, got {seed!r}", key="seed")
    s = p.scale if scale is None else _number(scale, "scale")
    if not 0.05 <= s <= 2.0:
        raise VisposeError(f"scale must lie in [0.05, 2], got {s:g}", key="scale", hint="1 = 2448 x 2048")
    t = _number(turbidity, "turbidity")
    if not 0.0 <= t <= 10.0:
        raise VisposeError(f"turbidity must lie in [0, 10], got {t:g}", key="turbidity", hint="1 = typical, 0 = clear")
    e = p.exposure_s if motion_blur is None else _number(motion_blur, "motion_blur")
    if not 0.0 <= e <= 0.2:
        raise VisposeError(f"motion blur exposure must lie in [0, 0.2] s, got {e:g}", key="motion_blur")
    if isinstance(occluders, bool) or not isinstance(occluders, int) or not 0 <= occluders <= MAX_OCCLUDERS_PER_HANDLE:
        raise VisposeError(
            f"occluders must be a whole number in [0, {MAX_OCCLUDERS_PER_HANDLE}], got {occluders!r}",
            key="occluders",
            hint=f"0 = none, {OCCLUDERS_PER_HANDLE} = every preset's",
        )
    return SynthSettings(
        p.name, n, int(seed), s, t, e, p.texture_size, p.terrain_cells, p.n_rocks, occluders_per_handle=occluders
    )


def with_frames(settings: SynthSettings, frames: int) -> SynthSettings:
    """A copy with another frame count (benchmarks)."""
    return replace(settings, frames=int(frames))


__all__ = ["FRAME_RATE_HZ", "PRESETS", "UWHANDLES_CAMERA", "Preset", "SynthSettings", "resolve_settings", "with_frames"]
