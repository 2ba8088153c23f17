"""Synthetic UWHandles sequences with exact ground truth (the project's embedded default data).

``generate(out_dir, preset="tiny", ...)`` renders a seafloor scene with the three handles on
tagged mount plates and four 4-inch tag plates, seen by the real UWHandles fisheye camera on a
manipulator's wrist, under an underwater image model; see docs/synthetic.md.
"""

from uwhandles.synth.generate import SynthResult, generate
from uwhandles.synth.presets import PRESETS, Preset, SynthSettings, resolve_settings

__all__ = ["PRESETS", "Preset", "SynthResult", "SynthSettings", "generate", "resolve_settings"]
