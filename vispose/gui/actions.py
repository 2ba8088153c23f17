"""Everything the annotator can do, as plain methods (no GL, no widgets).

:class:`Actions` is the base of :class:`vispose.gui.app.AnnotatorApp`; key bindings
(:mod:`vispose.gui.shortcuts`), buttons and tests all call these methods. Project edits go
through the session's command stack (undoable); view changes go to :class:`GuiState`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from vispose.errors import VisposeError
from vispose.gui import autosave, editing
from vispose.gui.commands import (
    AddInstance,
    DeleteInstance,
    Rename,
    SetCategory,
    SetPose,
)
from vispose.gui.consistency_actions import ConsistencyActions
from vispose.gui.place_actions import PlaceActions
from vispose.gui.session import Session
from vispose.gui.state import GuiState, Prompt
from vispose.gui.timeline import PlaybackClock
from vispose.gui.view_actions import ViewActions
from vispose.io_utils import model_path_text
from vispose.project import AnnotationProject
from vispose.typing import F64

_AXES = np.eye(3)


class Actions(PlaceActions, ConsistencyActions, ViewActions):
    """The annotator's actions over a :class:`Session` and a :class:`GuiState`."""

    def __init__(self, session: Session, state: GuiState | None = None) -> None:
        self.session = session
        self.state = state or GuiState()
        self.clock = PlaybackClock(self.state.playback.fps)
        self.state.frame = self._first_posed()
        ids = sorted(session.project.instances)
        self.state.selected = ids[0] if ids else None
        rec = autosave.find_recovery(session.path)
        if rec is not None:
            self.state.prompt = Prompt("recover", rec.describe() + ". Restore it?")
        elif session.warnings:
            self.state.prompt = Prompt("info", "\n".join(session.warnings))

    # ------------------------------------------------------------------ helpers
    @property
    def project(self) -> AnnotationProject:
        return self.session.project

    def _first_posed(self) -> int:
        posed = self.session.posed_frames()
        return posed[0] if posed else 0

    def selected_pose(self) -> F64 | None:
        sel = self.state.selected
        if sel is None or sel not in self.project.instances:
            return None
        T = self.project.world_T_obj(sel, self.frame_name())
        return None if T is None else np.array(T)

    def _pose(self, instance_id: int) -> F64:
        """The object's pose in the current frame (:meth:`AnnotationProject.world_T_obj`); an object
        on a moving body with no pose here cannot be edited in this frame."""
        T = self.project.world_T_obj(instance_id, self.frame_name())
        if T is None:
            raise VisposeError(
                f"frame {self.frame_name()} has no pose of the body object {instance_id} is mounted on",
                hint="step to a frame where tag SLAM posed the body",
            )
        return np.array(T)

    def _need_camera(self) -> F64 | None:
        T = self.world_T_cam()
        if T is None:
            self.say(f"frame {self.frame_name()} has no camera pose: step to a posed frame to edit")
        return T

    # ------------------------------------------------------------------ file
    def undo(self) -> None:
        cmd = self.session.stack.undo()
        self.say(f"undid {cmd.label}" if cmd else "nothing to undo")
        self._fix_selection()

    def redo(self) -> None:
        cmd = self.session.stack.redo()
        self.say(f"redid {cmd.label}" if cmd else "nothing to redo")
        self._fix_selection()

    def _fix_selection(self) -> None:
        if self.state.selected is not None and self.state.selected not in self.project.instances:
            ids = sorted(self.project.instances)
            self.state.selected = ids[-1] if ids else None

    def save(self) -> Path:
        path = self.session.save()
        self.say(f"saved {path.name}")
        return path

    def export(self, out_path: str | Path, **options: Any) -> Path:
        """Write the COCO export, exactly as ``vispose export`` does."""
        from vispose.export import export_coco

        export_coco(self.project, out_path, **options)
        self.say(f"exported {Path(out_path).name}")
        return Path(out_path)

    def request_quit(self) -> None:
        """Close the annotator, asking first when there are unsaved changes."""
        if self.session.dirty:
            self.state.prompt = Prompt("quit", "There are unsaved changes. Save them before quitting?")
        else:
            self.state.should_close = True

    def answer_quit(self, choice: str) -> None:
        """``save`` (save, then quit), ``discard`` (quit, drop the autosave) or ``cancel``."""
        if choice == "save":
            self.save()
            self.state.should_close = True
        elif choice == "discard":
            self.session.autosaver.saved()  # nothing pending, no recovery file left behind
            self.state.should_close = True
        elif choice != "cancel":
            raise VisposeError(f"unknown answer {choice!r}", hint="use save, discard or cancel")
        self.state.prompt = None

    def answer_recovery(self, choice: str) -> None:
        """``recover`` the autosaved work (unsaved until Ctrl+S) or ``discard`` it."""
        if choice == "recover":
            self.session.recover()
            self._fix_selection()
            if self.state.selected is None and self.project.instances:
                self.state.selected = sorted(self.project.instances)[0]
            self.say("recovered the autosaved work; save it with Ctrl+S")
        elif choice == "discard":
            autosave.discard_recovery(self.session.path)
            self.say("discarded the autosaved work")
        else:
            raise VisposeError(f"unknown answer {choice!r}", hint="use recover or discard")
        self.state.prompt = None

    # ------------------------------------------------------------------ objects
    def select(self, instance_id: int | None) -> None:
        if instance_id is not None and instance_id not in self.project.instances:
            raise VisposeError(f"no object instance with id {instance_id}")
        self.state.selected = instance_id

    def select_next(self, direction: int = 1) -> None:
        ids = sorted(self.project.instances)
        if not ids:
            return
        cur = self.state.selected
        i = ids.index(cur) if cur in ids else -1
        self.state.selected = ids[(i + direction) % len(ids)]

    def deselect(self) -> None:
        self.state.selected = None

    def add_object(self, model: str, world_T_obj: ArrayLike | None = None, name: str | None = None) -> int:
        """Add an instance of ``model`` (registry name or mesh file); placed in front of the
        camera when no pose is given. Selects and returns it. A relative mesh path is relative
        to the working folder (held absolute; the project file stores it relative to itself)."""
        model = model_path_text(model, Path.cwd(), to_file=False)
        if world_T_obj is None:
            T_cam = self.world_T_cam()
            if T_cam is None:
                posed = self.session.posed_frames()
                T_cam = self.session.world_T_cam(posed[0]) if posed else None
            if T_cam is None:
                T_cam = np.eye(4)
            diameter = self.session.inputs.model_info(model).model_diameter()
            world_T_obj = editing.place_in_front(T_cam, max(0.3, 3.0 * diameter))
        cmd = self.session.apply(AddInstance(model, np.asarray(world_T_obj, dtype=np.float64), name=name))
        assert isinstance(cmd, AddInstance) and cmd.instance_id is not None
        self.state.selected = cmd.instance_id
        self.say(f"added {cmd.name}")
        return cmd.instance_id

    def duplicate_selected(self) -> int | None:
        sel = self._need_selection()
        if sel is None:
            return None
        src = self.project.instance(sel)
        T = np.array(src.world_T_obj)
        T[:3, 3] += np.array([0.02, 0.0, 0.0])
        return self.add_object(src.model, T, name=f"{src.name} copy")

    def delete_selected(self) -> None:
        sel = self._need_selection()
        if sel is not None:
            name = self.project.instance(sel).name
            self.session.apply(DeleteInstance(sel))
            self._fix_selection()
            self.say(f"deleted {name} (Ctrl+Z brings it back)")

    def rename(self, instance_id: int, name: str) -> None:
        old = self.project.instance(instance_id).name
        if name != old:
            self.session.apply(Rename(instance_id, old, name))

    def set_category(self, instance_id: int, model: str) -> None:
        old = self.project.instance(instance_id).model
        model = model_path_text(model, Path.cwd(), to_file=False)
        if model != old:
            self.session.inputs.model_info(model)  # a model that cannot be drawn is refused here
            self.session.apply(SetCategory(instance_id, old, model))

    # ------------------------------------------------------------------ pose editing
    def set_pose(self, instance_id: int, world_T_obj: ArrayLike, gesture: object = None) -> None:
        if self.project.instance(instance_id).locked:
            self.say(f"{self.project.instance(instance_id).name} is locked (Ctrl+L unlocks it)")
            return
        before = self._pose(instance_id)
        after = np.asarray(world_T_obj, dtype=np.float64)
        if not np.allclose(before, after, atol=1e-12):  # a mounted object's move edits body_T_obj (all frames)
            self.session.apply(SetPose(instance_id, before, after, gesture=gesture, frame=self.frame_name()))

    def nudge_translate(self, axis: int, sign: int, fine: bool | None = None) -> None:
        """One translation step along ``axis`` (0, 1, 2) of the edit frame, ``sign`` +-1."""
        sel, T_cam = self._need_selection(), self._need_camera()
        if sel is None or T_cam is None:
            return
        step = self._steps(fine)[0]
        T = editing.nudge_translation(self._pose(sel), _AXES[axis] * sign * step, self.state.edit.frame, T_cam)
        self.set_pose(sel, T)

    def nudge_rotate(self, axis: int, sign: int, fine: bool | None = None) -> None:
        """One rotation step about ``axis`` of the edit frame, through the object centre."""
        sel, T_cam = self._need_selection(), self._need_camera()
        if sel is None or T_cam is None:
            return
        step = self._steps(fine)[1]
        T = editing.nudge_rotation(self._pose(sel), _AXES[axis], sign * step, self.state.edit.frame, T_cam)
        self.set_pose(sel, T)

    def _steps(self, fine: bool | None) -> tuple[float, float]:
        e = self.state.edit
        use_fine = e.fine if fine is None else (fine or e.fine)
        if use_fine:
            return e.fine_translation, e.fine_rotation
        return e.coarse_translation, e.coarse_rotation

    def set_fields(self, fields: ArrayLike) -> None:
        """Set the selection's pose from typed ``[x, y, z, roll, pitch, yaw]`` (m, degrees) in
        ``state.edit.field_frame``."""
        sel = self._need_selection()
        if sel is None:
            return
        frame = self.state.edit.field_frame
        T_cam = self.world_T_cam() if frame == "camera" else None
        if frame == "camera" and T_cam is None:
            self._need_camera()
            return
        self.set_pose(sel, editing.fields_to_pose(fields, frame, T_cam))

    def fields(self) -> F64 | None:
        T = self.selected_pose()
        if T is None:
            return None
        frame = self.state.edit.field_frame
        T_cam = self.world_T_cam()
        if frame == "camera" and T_cam is None:
            return None
        return editing.pose_to_fields(T, frame, T_cam)

    def cycle_edit_frame(self) -> None:
        self.say(f"edit frame: {self.state.edit.cycle_frame()}")

    def set_edit_frame(self, frame: editing.EditFrame) -> None:
        self.state.edit.frame = editing._check_frame(frame)

    def toggle_fine(self) -> None:
        self.state.edit.fine = not self.state.edit.fine

    def drag_object(self, kind: str, start_world_T_obj: ArrayLike, delta_image_px: ArrayLike, gesture: object) -> None:
        """Apply a viewport drag to the selection: ``translate`` (image-plane slide by the image
        pixel delta), ``rotate`` or ``roll`` (about the centre, by the delta in screen-sized
        image pixels). ``gesture`` merges the whole drag into one undo step."""
        sel, T_cam = self._need_selection(), self._need_camera()
        if sel is None or T_cam is None:
            return
        if kind == "translate":
            T = editing.drag_translate(start_world_T_obj, T_cam, self.session.camera, delta_image_px)
        elif kind in ("rotate", "roll"):
            T = editing.drag_rotate(start_world_T_obj, T_cam, delta_image_px, roll=kind == "roll")
        else:
            raise VisposeError(f"unknown drag {kind!r}", hint="use translate, rotate or roll")
        self.set_pose(sel, T, gesture=gesture)

    def wheel_object(self, clicks: float, fine: bool = False, gesture: object = None) -> None:
        """Move the selection along its viewing ray (positive clicks: away from the camera)."""
        sel, T_cam = self._need_selection(), self._need_camera()
        if sel is None or T_cam is None:
            return
        T0 = self._pose(sel)
        rng = float(np.linalg.norm(editing.object_in_camera(T0, T_cam)[:3, 3]))
        dist = editing.wheel_distance(clicks, rng, 0.002 if fine else 0.02)
        self.set_pose(sel, editing.move_along_ray(T0, T_cam, dist), gesture=gesture)


__all__ = ["Actions"]
