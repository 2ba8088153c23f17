"""The annotation project: the one data model the annotator edits and the exporter reads.

No widget or GL code lives here. Every edit is a plain method on :class:`AnnotationProject`
(the GUI wraps each in an undo command, or snapshots with :meth:`AnnotationProject.copy` /
:meth:`AnnotationProject.to_dict`). Frames are named by their image file name (as listed in
the image folder), so flags survive frames being added to or removed from the folder.

Conventions: ``world_T_obj`` is a 4x4 rigid transform mapping points from the object model
frame to the world frame of the camera poses (metres). An object mounted on a moving body
(``body``) stores ``body_T_obj`` instead; its world pose is per frame,
``world_T_body(frame) @ body_T_obj``, and :meth:`AnnotationProject.world_T_obj` is the one
place that rule lives (``body_poses`` holds ``world_T_body`` per frame, read from tag SLAM's
trajectories by :mod:`vispose.project.bodies`).
"""

from __future__ import annotations

import datetime
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vispose import __version__
from vispose.errors import VisposeError
from vispose.transforms import invert_T, orthonormalize
from vispose.typing import F64


class ExcludeReason(str, Enum):
    """Why a frame is left out of the export."""

    MANUAL = "manual"
    TAGSLAM_QUALITY = "tagslam_quality"
    BLUR = "blur"


REASONS = tuple(r.value for r in ExcludeReason)


def utc_now() -> str:
    """The current time as ISO 8601 UTC with seconds (``2026-12-13T08:30:00Z``)."""
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


#: Rotations further than this from orthonormal are projected back when a pose is stored.
ORTHONORMAL_EPS = 1e-14


def check_rigid(T: ArrayLike, what: str = "world_T_obj", tol: float = 1e-5) -> F64:
    """A copy of ``T`` as a read-only float64 (4, 4) rigid transform; raise if it is not one.

    Within ``tol`` of a rigid transform it is accepted and its rotation re-orthonormalised
    (:func:`orthonormalize`): this is the one place every stored object pose passes through."""
    m = np.array(T, dtype=np.float64)
    if m.shape != (4, 4):
        raise VisposeError(f"{what} must be a 4x4 matrix, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise VisposeError(f"{what} has NaN or infinite values")
    R = m[:3, :3]
    if (
        np.abs(R @ R.T - np.eye(3)).max() > tol
        or abs(np.linalg.det(R) - 1.0) > tol
        or np.abs(m[3] - (0, 0, 0, 1)).max() > tol
    ):
        raise VisposeError(f"{what} is not a rigid transform (rotation must be orthonormal, det +1)")
    if np.abs(R @ R.T - np.eye(3)).max() > ORTHONORMAL_EPS:  # exact ones are kept bit for bit
        m[:3, :3] = orthonormalize(R)
    m[3] = (0.0, 0.0, 0.0, 1.0)
    m.setflags(write=False)
    return m


@dataclass(frozen=True, eq=False)
class ObjectInstance:
    """One physical object placed in the scene.

    ``id`` (> 0) is the instance id, also the value of the object in rendered id buffers;
    ``model`` is the model name in the registry (or a model file path), which is also the
    category: several instances of one model share one category. ``pose`` is ``world_T_obj``,
    or ``body_T_obj`` when the object is mounted on the moving body ``body`` (then its world pose
    is per frame: :meth:`AnnotationProject.world_T_obj`). ``locked``: the annotator
    marked the pose final; the GUI refuses to move it and ``project place``/``refine`` skip it
    unless told to (``--force``). ``uncertainty``: the 1-sigma of this pose from the fit that
    gave it (a :class:`vispose.project.uncertainty.PoseUncertainty`), None when unknown; any
    other change of the pose drops it.
    """

    id: int
    model: str
    name: str
    pose: F64
    locked: bool = False
    uncertainty: Any = None
    body: str | None = None

    @property
    def world_T_obj(self) -> F64:
        """The pose of a static object; a mounted one has none without a frame (an error
        naming :meth:`AnnotationProject.world_T_obj`, never its body-frame pose read as a world pose)."""
        if self.body is not None:
            raise VisposeError(
                f"object {self.id} is mounted on the moving body {self.body!r}: its world pose is per frame",
                key="objects",
                hint="this handles static objects only; a mounted one is moved by its body_T_obj "
                "(drag or nudge it in the annotator)",
            )
        return self.pose

    @property
    def body_T_obj(self) -> F64:
        """The pose on its body of a mounted object (an error for a static one)."""
        if self.body is None:
            raise VisposeError(f"object {self.id} is not mounted on a body", key="objects")
        return self.pose

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ObjectInstance):
            return NotImplemented
        return (
            self.id == other.id
            and self.model == other.model
            and self.name == other.name
            and self.locked == other.locked
            and self.body == other.body
            and _uncertainty_key(self.uncertainty) == _uncertainty_key(other.uncertainty)
            and bool(np.array_equal(self.pose, other.pose))
        )

    __hash__ = None  # type: ignore[assignment]


def _uncertainty_key(u: Any) -> Any:
    return None if u is None else u.key()


@dataclass(frozen=True)
class InputRef:
    """An input file or folder: its absolute path in memory (relative to the project file on
    disk) and the sha256 recorded when the project last accepted it."""

    path: Path
    sha256: str


@dataclass(frozen=True)
class ProjectInputs:
    """What the project was built from. ``camera_name`` picks the entry of a multi-camera file."""

    images: InputRef
    camera: InputRef
    poses: InputRef
    camera_name: str | None = None
    quality: InputRef | None = None
    models: InputRef | None = None
    #: the folder of tag SLAM's ``trajectory_<body>.tum`` files (objects mounted on moving bodies)
    body_poses: InputRef | None = None
    #: the limit (m, rad) its poses were judged by (vispose.project.bodies; None: every pose kept)
    max_body_sigma: tuple[float, float] | None = None

    def named(self) -> list[tuple[str, InputRef]]:
        """``(key, ref)`` of every input that is set, in schema order."""
        out = [("images", self.images), ("camera", self.camera), ("poses", self.poses)]
        if self.quality is not None:
            out.append(("quality", self.quality))
        if self.models is not None:
            out.append(("models", self.models))
        if self.body_poses is not None:
            out.append(("body_poses", self.body_poses))
        return out


@dataclass(frozen=True)
class Provenance:
    """Who made the project and when (ISO 8601 UTC strings)."""

    tool_version: str = __version__
    created: str = ""
    modified: str = ""
    annotator: str | None = None


@dataclass(frozen=True)
class Category:
    """A COCO/BOP category: one per model name, ids stable once given."""

    id: int
    name: str


@dataclass
class AnnotationProject:
    """The annotation project (see the module docstring and ``docs/format.md``).

    Attributes are public for reading; change them through the edit methods so that
    ``revision`` (a counter the GUI can watch for unsaved changes) and ``provenance.modified``
    stay right.
    """

    inputs: ProjectInputs
    instances: dict[int, ObjectInstance] = field(default_factory=dict)
    category_ids: dict[str, int] = field(default_factory=dict)
    excluded_frames: dict[str, str] = field(default_factory=dict)
    excluded_objects: set[tuple[str, int]] = field(default_factory=set)
    provenance: Provenance = field(default_factory=Provenance)
    name: str = ""
    revision: int = 0
    #: ``{body: {frame: world_T_body}}`` of the moving bodies objects may be mounted on (frames
    #: without a pose of the body are absent); set by :func:`vispose.project.bodies.load_body_poses`.
    body_poses: dict[str, dict[str, F64]] = field(default_factory=dict)

    # ----------------------------------------------------------------------------- queries

    def instance(self, instance_id: int) -> ObjectInstance:
        """The instance with this id (VisposeError if there is none)."""
        try:
            return self.instances[int(instance_id)]
        except KeyError:
            raise VisposeError(f"no object instance with id {instance_id}", key="objects") from None

    def world_T_body(self, body: str, frame: str) -> F64 | None:
        """The pose of moving body ``body`` in frame ``frame`` (image file name), or None when
        tag SLAM gave it none there."""
        try:
            return self.body_poses[body].get(frame)
        except KeyError:
            raise VisposeError(
                f"no poses of the moving body {body!r}", key="body_poses", hint="give --body-poses with its trajectory"
            ) from None

    def world_T_obj(self, instance_id: int, frame: str) -> F64 | None:
        """The pose of an object in frame ``frame``: the one rule every reader of an object's
        world pose goes through. A static object's ``world_T_obj``; a mounted one's
        ``world_T_body(frame) @ body_T_obj``, or None in a frame with no pose of its body (that
        object has no label there; never a stale pose)."""
        inst = self.instance(instance_id)
        if inst.body is None:
            return inst.pose
        world_T_body = self.world_T_body(inst.body, frame)
        if world_T_body is None:
            return None
        return world_T_body @ inst.pose

    def is_mounted(self, instance_id: int) -> bool:
        """Whether the object is mounted on a moving body (its world pose is per frame)."""
        return self.instance(instance_id).body is not None

    def sorted_instances(self) -> list[ObjectInstance]:
        """Instances in id order (the order of export)."""
        return [self.instances[k] for k in sorted(self.instances)]

    def categories(self) -> list[Category]:
        """Every category the project has given an id, in id order."""
        return [Category(i, n) for n, i in sorted(self.category_ids.items(), key=lambda kv: kv[1])]

    def category_of(self, instance_id: int) -> Category:
        inst = self.instance(instance_id)
        return Category(self.category_ids[inst.model], inst.model)

    def is_frame_excluded(self, frame: str) -> bool:
        return frame in self.excluded_frames

    def frame_exclusion(self, frame: str) -> str | None:
        """The reason frame ``frame`` is excluded, or ``None``."""
        return self.excluded_frames.get(frame)

    def is_object_excluded(self, frame: str, instance_id: int) -> bool:
        """Whether instance ``instance_id`` is left out of frame ``frame`` (the frame itself may
        still be exported)."""
        return (frame, int(instance_id)) in self.excluded_objects

    def next_instance_id(self) -> int:
        return max(self.instances, default=0) + 1

    # ----------------------------------------------------------------------------- edits

    def _changed(self) -> None:
        self.revision += 1
        self.provenance = replace(self.provenance, modified=utc_now(), tool_version=__version__)

    def _category(self, model: str) -> int:
        model = str(model).strip()
        if not model:
            raise VisposeError("an object needs a model name", key="model")
        if model not in self.category_ids:
            self.category_ids[model] = max(self.category_ids.values(), default=0) + 1
        return self.category_ids[model]

    def add_instance(
        self,
        model: str,
        world_T_obj: ArrayLike | None = None,
        *,
        name: str | None = None,
        instance_id: int | None = None,
        locked: bool = False,
        uncertainty: Any = None,
        body: str | None = None,
        body_T_obj: ArrayLike | None = None,
    ) -> ObjectInstance:
        """Place a new instance of ``model``; returns it. ``instance_id`` defaults to the next free
        id; ``name`` to ``<model>_<id>``; ``world_T_obj`` to the identity. With ``body`` the object
        is mounted on that moving body (one of ``body_poses``) at ``body_T_obj`` instead."""
        iid = self.next_instance_id() if instance_id is None else int(instance_id)
        if iid <= 0:
            raise VisposeError(f"instance ids must be positive, got {iid}", key="objects.id")
        if iid in self.instances:
            raise VisposeError(f"instance id {iid} is already used", key="objects.id")
        if body is None:
            if body_T_obj is not None:
                raise VisposeError(f"object {iid}: body_T_obj without a body", key="objects", hint="name its body")
            T = check_rigid(np.eye(4) if world_T_obj is None else world_T_obj)
        else:
            self._check_body(iid, body, world_T_obj)
            T = check_rigid(np.eye(4) if body_T_obj is None else body_T_obj, "body_T_obj")
        self._category(model)
        name = name if name is not None else f"{model}_{iid}"
        inst = ObjectInstance(iid, str(model).strip(), name, T, bool(locked), uncertainty, body)
        self.instances[iid] = inst
        self._changed()
        return inst

    def _check_body(self, instance_id: int, body: str, world_T_obj: ArrayLike | None) -> None:
        if world_T_obj is not None:
            raise VisposeError(
                f"object {instance_id} gives both world_T_obj and body {body!r}",
                key="objects",
                hint="a mounted object gives body_T_obj (its pose on the body) instead of world_T_obj",
            )
        if body not in self.body_poses:
            known = ", ".join(sorted(self.body_poses)) or "none: give --body-poses DIR"
            raise VisposeError(
                f"object {instance_id} is mounted on the unknown body {body!r}",
                key="objects",
                hint=f"bodies with poses: {known}",
            )

    def insert_instance(self, instance: ObjectInstance) -> ObjectInstance:
        """Put back an instance exactly as given (undo of :meth:`delete_instance`)."""
        mounted = instance.body is not None
        return self.add_instance(
            instance.model,
            None if mounted else instance.pose,
            name=instance.name,
            instance_id=instance.id,
            locked=instance.locked,
            uncertainty=instance.uncertainty,
            body=instance.body,
            body_T_obj=instance.pose if mounted else None,
        )

    def duplicate_instance(self, instance_id: int, offset_world: ArrayLike | None = None) -> ObjectInstance:
        """A copy of an instance (same model and pose, shifted by ``offset_world`` metres in the
        world frame if given; a mounted object's copy is mounted on the same body, shifted along
        the body's axes) under the next free id."""
        src = self.instance(instance_id)
        T = np.array(src.pose)
        if offset_world is not None:
            T[:3, 3] += np.asarray(offset_world, dtype=np.float64).reshape(3)
        name = f"{src.name} copy"
        if src.body is not None:
            return self.add_instance(src.model, name=name, body=src.body, body_T_obj=T)
        return self.add_instance(src.model, T, name=name)

    def delete_instance(self, instance_id: int) -> ObjectInstance:
        """Remove an instance (and its per-frame exclusions); returns the removed instance."""
        inst = self.instance(instance_id)
        del self.instances[inst.id]
        self.excluded_objects = {p for p in self.excluded_objects if p[1] != inst.id}
        self._changed()
        return inst

    def rename_instance(self, instance_id: int, name: str) -> ObjectInstance:
        inst = replace(self.instance(instance_id), name=str(name))
        self.instances[inst.id] = inst
        self._changed()
        return inst

    def set_world_T_obj(
        self, instance_id: int, world_T_obj: ArrayLike, uncertainty: Any = None, *, frame: str | None = None
    ) -> ObjectInstance:
        """Move an instance: ``world_T_obj`` (4, 4) maps model-frame points to the world.
        ``uncertainty``: the new pose's (a ``PoseUncertainty``); without it an earlier one is
        kept only when the pose is unchanged. A mounted object is moved as seen in ``frame``: its
        ``body_T_obj`` becomes ``world_T_body(frame)^-1 @ world_T_obj``, once for all frames,
        and ``uncertainty`` is that of its ``body_T_obj``, in the body's frame (what refine's and
        the click solve's fits of a mounted object give; :meth:`set_pose`)."""
        old = self.instance(instance_id)
        if old.body is None:
            return self.set_pose(instance_id, check_rigid(world_T_obj), uncertainty)
        if frame is None:
            raise VisposeError(
                f"object {old.id} is mounted on the moving body {old.body!r}: a world pose needs its frame",
                key="objects",
                hint="move it in the annotator, which edits body_T_obj",
            )
        world_T_body = self.world_T_body(old.body, frame)
        if world_T_body is None:
            raise VisposeError(
                f"frame {frame} has no pose of body {old.body!r}, so object {old.id} cannot be moved there",
                hint="move it on a frame where tag SLAM posed the body",
            )
        return self.set_pose(instance_id, invert_T(world_T_body) @ check_rigid(world_T_obj), uncertainty)

    def set_pose(self, instance_id: int, pose: ArrayLike, uncertainty: Any = None) -> ObjectInstance:
        """Set the stored pose as it is: ``world_T_obj``, or a mounted object's ``body_T_obj``
        (the undo of a move restores it bit for bit). Uncertainty as in :meth:`set_world_T_obj`;
        a mounted object's is of its ``body_T_obj``, in the body's frame."""
        old = self.instance(instance_id)
        T = check_rigid(pose, "world_T_obj" if old.body is None else "body_T_obj")
        if uncertainty is None and np.array_equal(T, old.pose):
            uncertainty = old.uncertainty
        inst = replace(old, pose=T, uncertainty=uncertainty)
        self.instances[inst.id] = inst
        self._changed()
        return inst

    def set_locked(self, instance_id: int, locked: bool) -> ObjectInstance:
        """Lock (the pose is final) or unlock an instance."""
        inst = replace(self.instance(instance_id), locked=bool(locked))
        self.instances[inst.id] = inst
        self._changed()
        return inst

    def set_category(self, instance_id: int, model: str) -> ObjectInstance:
        """Change which model (category) an instance is."""
        self._category(model)
        inst = replace(self.instance(instance_id), model=str(model).strip())
        self.instances[inst.id] = inst
        self._changed()
        return inst

    def exclude_frame(self, frame: str, reason: str | ExcludeReason = ExcludeReason.MANUAL) -> None:
        """Leave frame ``frame`` (image file name) out of the export, for ``reason``."""
        value = reason.value if isinstance(reason, ExcludeReason) else str(reason)
        if value not in REASONS:
            raise VisposeError(f"unknown exclusion reason {value!r}", hint=f"use one of {', '.join(REASONS)}")
        self.excluded_frames[str(frame)] = value
        self._changed()

    def exclude_frames(self, frames: Iterable[str], reason: str | ExcludeReason = ExcludeReason.MANUAL) -> int:
        """:meth:`exclude_frame` for many frames at once (one revision); returns how many."""
        value = reason.value if isinstance(reason, ExcludeReason) else str(reason)
        if value not in REASONS:
            raise VisposeError(f"unknown exclusion reason {value!r}", hint=f"use one of {', '.join(REASONS)}")
        n = 0
        for f in frames:
            self.excluded_frames[str(f)] = value
            n += 1
        self._changed()
        return n

    def include_frame(self, frame: str) -> str | None:
        """Take a frame back into the export; returns the reason it had been excluded for."""
        reason = self.excluded_frames.pop(str(frame), None)
        self._changed()
        return reason

    def exclude_object_in_frame(self, frame: str, instance_id: int) -> None:
        """Leave one instance out of one frame (it still occludes the others there)."""
        self.instance(instance_id)
        self.excluded_objects.add((str(frame), int(instance_id)))
        self._changed()

    def include_object_in_frame(self, frame: str, instance_id: int) -> None:
        self.excluded_objects.discard((str(frame), int(instance_id)))
        self._changed()

    def set_annotator(self, annotator: str | None) -> None:
        self.provenance = replace(self.provenance, annotator=annotator or None)
        self._changed()

    # ----------------------------------------------------------------------------- snapshots

    def copy(self) -> AnnotationProject:
        """An independent copy (instances and inputs are immutable, so this is cheap)."""
        return AnnotationProject(
            inputs=self.inputs,
            instances=dict(self.instances),
            category_ids=dict(self.category_ids),
            excluded_frames=dict(self.excluded_frames),
            excluded_objects=set(self.excluded_objects),
            provenance=self.provenance,
            name=self.name,
            revision=self.revision,
            body_poses=self.body_poses,
        )

    def __deepcopy__(self, memo: dict[int, Any]) -> AnnotationProject:
        return self.copy()


def fresh_provenance(annotator: str | None = None) -> Provenance:
    now = utc_now()
    return Provenance(tool_version=__version__, created=now, modified=now, annotator=annotator or None)
