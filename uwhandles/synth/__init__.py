"""Synthetic UWHandles sequences with exact ground truth (the project's embedded default data).

``generate(out_dir, preset="tiny", ...)`` renders a seafloor scene with the three handles on
tagged mount plates and four 4-inch tag plates, seen by the real UWHandles fisheye camera on a
manipulator's wrist, under an underwater image model; see docs/synthetic.md.
"""

from uwhandles.synth.presets import PRESETS, Preset, SynthSettings, resolve_settings

try:
    from uwhandles.synth.generate import SynthResult, generate
except ModuleNotFoundError as exc:  # the generator renders (trimesh, moderngl); the presets do not,
    if (exc.name or "").split(".")[0] not in ("trimesh", "moderngl"):  # so the CLI (uwhandles synth
        raise  # --help lists them) still runs on a machine without those, as the GPU pilot's
    _MISSING = exc.name

    def __getattr__(name: str) -> object:
        if name in ("SynthResult", "generate"):
            raise ImportError(f"uwhandles.synth.{name} needs {_MISSING}, which is not installed")
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["PRESETS", "Preset", "SynthResult", "SynthSettings", "generate", "resolve_settings"]
