"""Opening what a project points to: camera, frames, camera poses, model registry.

``open_inputs`` is what both the exporter and the annotator call; nothing here renders.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from vispose.camera import CameraModel
from vispose.errors import VisposeError
from vispose.poses import load_pose_csv, match_poses
from vispose.project.model import AnnotationProject
from vispose.project.quality import FrameQuality, load_quality_csv
from vispose.project.store import check_inputs
from vispose.sequence import ImageSequence
from vispose.typing import F64


@dataclass
class OpenedInputs:
    """A project's inputs, loaded.

    ``world_T_cam[i]`` is the pose of frame ``sequence.frames[i]`` or ``None`` (pose-less);
    ``unmatched_poses`` names pose rows whose image is not in the folder.
    """

    project: AnnotationProject
    camera: CameraModel
    sequence: ImageSequence
    world_T_cam: list[F64 | None]
    unmatched_poses: list[str]
    quality: dict[str, FrameQuality] | None
    registry: Any
    _models: dict[str, Any] = field(default_factory=dict, repr=False)

    def model_info(self, model: str) -> Any:
        """The :class:`vispose.models.ModelInfo` of a model name (or model file path)."""
        if model not in self._models:
            from vispose.models import resolve_model

            try:
                self._models[model] = resolve_model(model, self.registry)
            except VisposeError as exc:
                raise VisposeError(
                    f"model {model!r} of the project cannot be resolved: {exc.message}",
                    path=exc.path,
                    key=exc.key,
                    hint=exc.hint or "add it to the models registry (--models) or give a model file",
                ) from None
        return self._models[model]

    def export_frames(self) -> list[int]:
        """Indices of the frames an export covers: posed and not excluded, in frame order."""
        return [
            i
            for i, T in enumerate(self.world_T_cam)
            if T is not None and not self.project.is_frame_excluded(self.sequence.frames[i])
        ]

    def poses_by_name(self) -> dict[str, F64]:
        """``{image file name: world_T_cam}`` of every posed frame."""
        return {n: T for n, T in zip(self.sequence.frames, self.world_T_cam, strict=True) if T is not None}

    def poseless_frames(self) -> list[int]:
        return [i for i, T in enumerate(self.world_T_cam) if T is None]


def open_inputs(project: AnnotationProject, *, verify: bool = True) -> OpenedInputs:
    """Load camera, frames, poses, quality and registry. ``verify`` re-checks the input
    hashes first (a changed or missing input is a :class:`VisposeError`)."""
    from vispose.camera.files import load_camera
    from vispose.models import default_registry, load_registry

    if verify:
        problems = check_inputs(project)
        if problems:
            raise problems[0].error()
    inp = project.inputs
    camera = load_camera(inp.camera.path, inp.camera_name)
    sequence = ImageSequence.from_folder(inp.images.path)
    poses = load_pose_csv(inp.poses.path)
    matched = match_poses(sequence, poses)
    quality = load_quality_csv(inp.quality.path) if inp.quality is not None else None
    # the registry's files were held to its folder when the project was loaded or made, with the
    # user's --allow-outside (vispose.project.store.check_inputs_inside)
    registry = load_registry(inp.models.path, allow_outside=True) if inp.models is not None else default_registry()
    return OpenedInputs(project, camera, sequence, matched.world_T_cam, matched.unmatched, quality, registry)
