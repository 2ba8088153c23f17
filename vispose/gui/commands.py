"""Undo/redo: every edit of the annotation project is a :class:`Command` on a :class:`CommandStack`.

Commands call the project's own edit methods (:class:`vispose.project.AnnotationProject`) and
remember what they need to put things back, so the project stays the single source of truth
and the GUI never edits its attributes directly. A mouse drag is one undo step: consecutive
pose commands carrying the same ``gesture`` token merge into one.

Unsaved changes: every command that is applied gets a fresh serial number; the project is
clean when the command on top of the undo stack is the one that was on top at the last save
(so undoing back to the saved state makes it clean again).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vispose.project import AnnotationProject, ObjectInstance
from vispose.typing import F64

_serials = itertools.count(1)


class Command:
    """One reversible edit. Subclasses implement :meth:`apply` and :meth:`revert`."""

    label: str = "edit"
    serial: int = 0

    def apply(self, project: AnnotationProject) -> None:
        raise NotImplementedError

    def revert(self, project: AnnotationProject) -> None:
        raise NotImplementedError

    def merge(self, other: Command) -> bool:
        """Absorb ``other`` (already applied) into this command; True if it did."""
        return False


@dataclass
class SetPose(Command):
    """Move an instance from ``before`` to ``after`` (both ``world_T_obj``, 4x4, as seen in
    ``frame``: an object mounted on a moving body has its ``body_T_obj`` set from them, once for
    all frames; undo restores the stored pose it had)."""

    instance_id: int
    before: F64
    after: F64
    gesture: object = None
    label: str = "move object"
    #: the new pose's uncertainty (a PoseUncertainty, from the fit that gave it), None: unknown
    after_uncertainty: object = None
    before_uncertainty: object = None
    frame: str = ""
    #: the stored pose before the first apply (a mounted object's body_T_obj), restored by revert
    before_stored: F64 | None = None

    def apply(self, project: AnnotationProject) -> None:
        inst = project.instance(self.instance_id)
        if self.before_stored is None:
            self.before_stored = inst.pose
        now = project.world_T_obj(inst.id, self.frame)
        if self.before_uncertainty is None and now is not None and np.array_equal(now, self.before):
            self.before_uncertainty = inst.uncertainty
        project.set_world_T_obj(self.instance_id, self.after, self.after_uncertainty, frame=self.frame)

    def revert(self, project: AnnotationProject) -> None:
        if self.before_stored is not None:
            project.set_pose(self.instance_id, self.before_stored, self.before_uncertainty)
        else:
            project.set_world_T_obj(self.instance_id, self.before, self.before_uncertainty, frame=self.frame)

    def merge(self, other: Command) -> bool:
        if (
            isinstance(other, SetPose)
            and self.gesture is not None
            and other.gesture == self.gesture
            and other.instance_id == self.instance_id
        ):
            self.after, self.after_uncertainty = other.after, other.after_uncertainty
            return True
        return False


@dataclass
class AddInstance(Command):
    """Place a new instance (its id chosen at the first apply and kept for redo)."""

    model: str
    world_T_obj: F64
    name: str | None = None
    instance_id: int | None = None
    label: str = "add object"

    def apply(self, project: AnnotationProject) -> None:
        inst = project.add_instance(self.model, self.world_T_obj, name=self.name, instance_id=self.instance_id)
        self.instance_id, self.name = inst.id, inst.name

    def revert(self, project: AnnotationProject) -> None:
        assert self.instance_id is not None
        project.delete_instance(self.instance_id)


@dataclass
class DeleteInstance(Command):
    """Remove an instance; undo puts it back with its per-frame exclusions."""

    instance_id: int
    removed: ObjectInstance | None = None
    exclusions: list[str] = field(default_factory=list)
    label: str = "delete object"

    def apply(self, project: AnnotationProject) -> None:
        self.exclusions = sorted(f for f, i in project.excluded_objects if i == self.instance_id)
        self.removed = project.delete_instance(self.instance_id)

    def revert(self, project: AnnotationProject) -> None:
        assert self.removed is not None
        project.insert_instance(self.removed)
        for frame in self.exclusions:
            project.exclude_object_in_frame(frame, self.instance_id)


@dataclass
class Rename(Command):
    instance_id: int
    before: str
    after: str
    label: str = "rename object"

    def apply(self, project: AnnotationProject) -> None:
        project.rename_instance(self.instance_id, self.after)

    def revert(self, project: AnnotationProject) -> None:
        project.rename_instance(self.instance_id, self.before)


@dataclass
class SetLocked(Command):
    """Lock or unlock an object (saved with the project, so a reopen or a crash restore keeps it)."""

    instance_id: int
    locked: bool
    label: str = "lock object"

    def apply(self, project: AnnotationProject) -> None:
        project.set_locked(self.instance_id, self.locked)

    def revert(self, project: AnnotationProject) -> None:
        project.set_locked(self.instance_id, not self.locked)


@dataclass
class SetCategory(Command):
    instance_id: int
    before: str
    after: str
    label: str = "change category"

    def apply(self, project: AnnotationProject) -> None:
        project.set_category(self.instance_id, self.after)

    def revert(self, project: AnnotationProject) -> None:
        project.set_category(self.instance_id, self.before)


@dataclass
class SetFrameExcluded(Command):
    """Exclude (``excluded=True``, with ``reason``) or include a frame; undo restores the old reason."""

    frame: str
    excluded: bool
    reason: str = "manual"
    previous: str | None = None
    label: str = "exclude frame"

    def apply(self, project: AnnotationProject) -> None:
        self.previous = project.frame_exclusion(self.frame)
        if self.excluded:
            project.exclude_frame(self.frame, self.reason)
        else:
            project.include_frame(self.frame)

    def revert(self, project: AnnotationProject) -> None:
        if self.previous is None:
            project.include_frame(self.frame)
        else:
            project.exclude_frame(self.frame, self.previous)


@dataclass
class SetObjectExcluded(Command):
    """Exclude or include one instance in one frame."""

    frame: str
    instance_id: int
    excluded: bool
    previous: bool = False
    label: str = "exclude object in frame"

    def _set(self, project: AnnotationProject, value: bool) -> None:
        if value:
            project.exclude_object_in_frame(self.frame, self.instance_id)
        else:
            project.include_object_in_frame(self.frame, self.instance_id)

    def apply(self, project: AnnotationProject) -> None:
        self.previous = project.is_object_excluded(self.frame, self.instance_id)
        self._set(project, self.excluded)

    def revert(self, project: AnnotationProject) -> None:
        self._set(project, self.previous)


class CommandStack:
    """The undo/redo history of one project.

    ``push`` applies a command and records it; ``undo``/``redo`` walk the history.
    ``listeners`` are called with the stack after every change (autosave, cache invalidation).
    """

    def __init__(self, project: AnnotationProject, limit: int = 2000) -> None:
        self.project = project
        self.limit = int(limit)
        self._undo: list[Command] = []
        self._redo: list[Command] = []
        self._saved_state = 0
        self.listeners: list[Callable[[CommandStack], Any]] = []

    # -- state -----------------------------------------------------------------------
    @property
    def state(self) -> int:
        """Serial of the command on top of the undo stack (0 = the loaded state)."""
        return self._undo[-1].serial if self._undo else 0

    @property
    def dirty(self) -> bool:
        """True when the project differs from the last save (or from what was loaded)."""
        return self.state != self._saved_state

    def mark_saved(self) -> None:
        self._saved_state = self.state

    def mark_dirty(self) -> None:
        """Force "unsaved" (e.g. after recovering from an autosave file)."""
        self._saved_state = -1

    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def undo_label(self) -> str | None:
        return self._undo[-1].label if self._undo else None

    def redo_label(self) -> str | None:
        return self._redo[-1].label if self._redo else None

    def __len__(self) -> int:
        return len(self._undo)

    # -- changes ---------------------------------------------------------------------
    def push(self, command: Command) -> Command:
        """Apply ``command`` and record it (merged into the previous one when it allows)."""
        command.apply(self.project)
        self._redo.clear()
        top = self._undo[-1] if self._undo else None
        if top is not None and top.serial != self._saved_state and top.merge(command):
            top.serial = next(_serials)
            self._notify()
            return top
        command.serial = next(_serials)
        self._undo.append(command)
        if len(self._undo) > self.limit:
            dropped = self._undo.pop(0)
            if dropped.serial == self._saved_state:
                self._saved_state = -1
        self._notify()
        return command

    def undo(self) -> Command | None:
        if not self._undo:
            return None
        cmd = self._undo.pop()
        cmd.revert(self.project)
        self._redo.append(cmd)
        self._notify()
        return cmd

    def redo(self) -> Command | None:
        if not self._redo:
            return None
        cmd = self._redo.pop()
        cmd.apply(self.project)
        self._undo.append(cmd)
        self._notify()
        return cmd

    def _notify(self) -> None:
        for fn in list(self.listeners):
            fn(self)


__all__ = [
    "AddInstance",
    "Command",
    "CommandStack",
    "DeleteInstance",
    "Rename",
    "SetCategory",
    "SetFrameExcluded",
    "SetLocked",
    "SetObjectExcluded",
    "SetPose",
]
