"""An editing session: the project, its opened inputs, the undo stack, autosave and prefetch.

No GL and no widgets: :class:`Session` is what the annotator edits, and what tests and scripts
drive directly. The project (:class:`vispose.project.AnnotationProject`) stays the one data
model; the session only wires it to the command stack and the autosaver.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.gui import autosave
from vispose.gui.commands import Command, CommandStack
from vispose.gui.tag_overlay import TagOverlay, load_tag_overlay
from vispose.gui.timeline import FramePrefetcher, suggested_outliers
from vispose.project import (
    PROJECT_SUFFIX,
    AnnotationProject,
    FrameQuality,
    OpenedInputs,
    check_inputs,
    load_project,
    new_project,
    open_inputs,
    save_project,
)
from vispose.typing import F64

if TYPE_CHECKING:
    import trimesh

#: Frames whose tag-SLAM reprojection RMS exceeds this many pixels are suggested for review.
OUTLIER_RMS_PX = 2.0


@dataclass
class Session:
    """One project being annotated (see the module docstring).

    ``clock`` gives seconds (monotonic); tests replace it to drive autosave deterministically.
    """

    project: AnnotationProject
    path: Path
    inputs: OpenedInputs
    autosave_delay: float = 2.0
    clock: Callable[[], float] = time.monotonic
    warnings: list[str] = field(default_factory=list)
    allow_outside: bool = False  # inputs may lie outside the project's folder (--allow-outside)

    def __post_init__(self) -> None:
        self.stack = CommandStack(self.project)
        self.autosaver = autosave.Autosaver(self.path, self.autosave_delay)
        self.stack.listeners.append(lambda _s: self.autosaver.edited(self.clock()))
        self.prefetcher = FramePrefetcher(self._decode, capacity=24)
        self.meshes: dict[str, trimesh.Trimesh] = {}
        self.tags: TagOverlay | None = None
        try:
            self.tags = load_tag_overlay(self.project.inputs.poses.path)
        except VisposeError as exc:  # a broken tag-SLAM file must not stop annotation
            self.warnings.append(f"tag overlay not shown: {exc}")

    # -- frames --------------------------------------------------------------------
    @property
    def camera(self) -> CameraModel:
        return self.inputs.camera

    @property
    def n_frames(self) -> int:
        return len(self.inputs.sequence)

    def frame_name(self, index: int) -> str:
        return self.inputs.sequence.frames[index]

    def world_T_cam(self, index: int) -> F64 | None:
        return self.inputs.world_T_cam[index]

    def posed_frames(self) -> list[int]:
        return [i for i, T in enumerate(self.inputs.world_T_cam) if T is not None]

    def _decode(self, index: int) -> NDArray[np.uint8]:
        cam = self.camera
        return self.inputs.sequence.read(index, expect_size=(cam.width, cam.height))

    def read_frame(self, index: int) -> NDArray[np.uint8]:
        """The full-resolution frame: the prefetcher's copy when it holds one, else decoded here
        (the same pixels either way; for readers outside the viewport, e.g. the background
        consistency measure, which then does not decode a frame the viewport already has)."""
        img = self.prefetcher.peek(index)
        return img if img is not None else self._decode(index)

    def frame_quality(self, index: int) -> FrameQuality | None:
        """The tag-SLAM quality row of a frame (None without a quality file or row)."""
        return self.inputs.quality.get(self.frame_name(index)) if self.inputs.quality else None

    def rms_px(self, index: int) -> float | None:
        q = self.frame_quality(index)
        return None if q is None or not math.isfinite(q.rms_px) else float(q.rms_px)

    def quality_flag(self, index: int) -> str:
        q = self.frame_quality(index)
        return "" if q is None else q.flag

    def is_flagged(self, index: int) -> bool:
        """Tag SLAM flagged the frame (single tag, ambiguous, large sigma, no tags ...)."""
        q = self.frame_quality(index)
        return q is not None and q.flagged

    def outlier_flags(self, rms_threshold: float = OUTLIER_RMS_PX) -> list[bool]:
        """Suggested outliers: high tag-SLAM RMS, or a frame tag SLAM flagged (single tag, ...)."""
        n = self.n_frames
        rms = [self.rms_px(i) for i in range(n)]
        return suggested_outliers(rms, [self.is_flagged(i) for i in range(n)], rms_threshold)

    def excluded_flags(self) -> list[bool]:
        return [self.project.is_frame_excluded(self.frame_name(i)) for i in range(self.n_frames)]

    # -- models --------------------------------------------------------------------
    def model_names(self) -> list[str]:
        return list(self.inputs.registry.names())

    def mesh(self, model: str) -> trimesh.Trimesh:
        """The trimesh of a model name or file (loaded once)."""
        if model not in self.meshes:
            self.meshes[model] = self.inputs.model_info(model).load_mesh()
        return self.meshes[model]

    # -- editing -------------------------------------------------------------------
    def apply(self, command: Command) -> Command:
        return self.stack.push(command)

    @property
    def dirty(self) -> bool:
        return self.stack.dirty

    def tick(self, *, force: bool = False) -> bool:
        """Let autosave write if due; returns True when it wrote the recovery file."""
        return self.autosaver.tick(self.clock(), self.project, force=force)

    def save(self, path: str | Path | None = None) -> Path:
        """Save the project (atomic, one backup) and drop the recovery file."""
        target = Path(path) if path is not None else self.path
        save_project(self.project, target)
        if target == self.path:
            self.stack.mark_saved()
            self.autosaver.saved()
        return target

    def recover(self) -> None:
        """Replace the project by the autosaved one (an undoable state: it marks unsaved)."""
        restored = autosave.load_recovery(self.path, allow_outside=self.allow_outside)
        restored.name = self.project.name or restored.name
        self.project = restored
        self.stack = CommandStack(restored)
        self.stack.listeners.append(lambda _s: self.autosaver.edited(self.clock()))
        self.stack.mark_dirty()
        self.autosaver.edited(self.clock())

    def close(self) -> None:
        self.prefetcher.close()


def _default_project_path(images: Path) -> Path:
    return images.absolute().parent / f"{images.absolute().name}{PROJECT_SUFFIX}"


def open_session(path: str | Path, *, autosave_delay: float = 2.0, allow_outside: bool = False) -> Session:
    """Open an existing project file. Missing or changed inputs become warnings (the GUI shows
    them) unless an input cannot be opened at all."""
    p = Path(path)
    project = load_project(p, verify="skip", allow_outside=allow_outside)
    warnings = [pr.error(p).message for pr in check_inputs(project)]
    inputs = open_inputs(project, verify=False)
    return Session(project, p, inputs, autosave_delay=autosave_delay, warnings=warnings, allow_outside=allow_outside)


def start_session(
    images: str | Path,
    camera: str | Path,
    poses: str | Path,
    *,
    camera_name: str | None = None,
    models: str | Path | None = None,
    quality: str | Path | None = None,
    objects: str | Path | None = None,
    project_path: str | Path | None = None,
    autosave_delay: float = 2.0,
) -> Session:
    """Start a new project over these inputs and save it at once (so autosave has a home).
    The project file defaults to ``<images folder>.vispose.json`` beside the folder."""
    target = Path(project_path) if project_path is not None else _default_project_path(Path(images))
    if target.exists():
        raise VisposeError(
            "a project file already exists there", path=target, hint="open it with: vispose annotate PROJECT"
        )
    from vispose.project.store import project_stem

    project = new_project(
        images,
        camera,
        poses,
        camera_name=camera_name,
        models=models,
        quality=quality,
        objects=objects,
        name=project_stem(target),
    )
    inputs = open_inputs(project, verify=False)  # a camera that does not load: no file written
    save_project(project, target)
    return Session(project, target, inputs, autosave_delay=autosave_delay)


__all__ = ["OUTLIER_RMS_PX", "Session", "open_session", "start_session"]
