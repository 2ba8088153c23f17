"""Placing and refining objects in the annotator (a mixin of :class:`~vispose.gui.actions.Actions`).

Plain methods, no widgets: each is one undoable edit through the command stack, and each calls
the same library code as ``vispose project place`` / ``refine`` (:mod:`vispose.project.placing`,
:mod:`vispose.project.refine`).

* :meth:`place_on_tag`: at the model's mount offset (``mount:`` in models.yaml, or one given)
  from a tag of the tag-SLAM map, then the orientation search about the tag's normal;
* :meth:`add_at_pixel`: a new object on the ray under a pixel, standing on the nearest tag's
  plane, turned by the orientation search (:mod:`vispose.project.refine.placement`);
* :meth:`place_from_clicks`: the least-squares pose from clicked model/image point pairs
  (collected with :meth:`pick_model_point` / :meth:`pick_image_point`), residual per click;
* :meth:`refine_selected`: align the outline with the image edges over K frames.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from vispose.errors import VisposeError
from vispose.gui.commands import SetLocked, SetPose
from vispose.gui.consistency_worker import measure_object
from vispose.gui.state import ClickPlacement, GuiState, MeasuredConsistency
from vispose.project.placing import (
    Click,
    TagMap,
    load_tag_map,
    place_on_tags,
    solve_from_clicks,
)
from vispose.typing import F64

if TYPE_CHECKING:
    from vispose.gui.session import Session
    from vispose.project import AnnotationProject


class PlaceActions:
    """Placement and refinement over ``self.session`` and ``self.state``."""

    session: Session
    state: GuiState
    if TYPE_CHECKING:  # provided by Actions (a definition here would shadow it at run time)

        @property
        def project(self) -> AnnotationProject: ...

    # say, _need_selection, world_T_cam, frame_name and add_object come from Actions / ViewActions
    # (declared there: stubs here would shadow them in the method resolution order)
    say: Any
    _need_selection: Any
    world_T_cam: Any
    frame_name: Any
    add_object: Any

    # ------------------------------------------------------------------ helpers
    def tag_map(self) -> TagMap | None:
        """The tag-SLAM map beside the project's camera poses (None without one)."""
        if "_tag_map" not in self.__dict__:
            try:
                self.__dict__["_tag_map"] = load_tag_map(self.project.inputs.poses.path)
            except VisposeError as exc:
                self.say(f"tag map not read: {exc}")
                self.__dict__["_tag_map"] = None
        return self.__dict__["_tag_map"]

    def _locked(self, instance_id: int) -> bool:
        if self.project.instance(instance_id).locked:
            self.say(f"{self.project.instance(instance_id).name} is locked (Ctrl+L unlocks it)")
            return True
        return False

    def _move(self, instance_id: int, world_T_obj: F64, label: str, uncertainty: Any = None) -> None:
        before = np.array(self.project.instance(instance_id).world_T_obj)
        after = np.asarray(world_T_obj, dtype=np.float64)
        self.session.apply(SetPose(instance_id, before, after, label=label, after_uncertainty=uncertainty))

    # ------------------------------------------------------------------ on a tag
    def place_on_tag(self, tag_id: int, offset_tag_T_obj: ArrayLike | None = None) -> None:
        """Put the selection at its mount offset from tag ``tag_id`` (one undo step)."""
        sel = self._need_selection()
        if sel is None or self._locked(sel):
            return
        tags = self.tag_map()
        if tags is None:
            raise VisposeError(
                "no tag map (poses.yaml) beside the camera poses", hint="run vispose tagslam to map the tags"
            )
        if int(tag_id) not in tags.world_T_tag:
            raise VisposeError(f"tag {tag_id} is not in the tag map", hint=f"mapped tags: {sorted(tags.world_T_tag)}")
        inst = self.project.instance(sel)
        offset = offset_tag_T_obj
        if offset is None:
            offset = self.session.inputs.model_info(inst.model).tag_T_obj
        if offset is None:
            raise VisposeError(
                f"model {inst.model!r} has no mount offset",
                hint="add 'mount: [x, y, z, qw, qx, qy, qz]' to models.yaml",
            )
        T, _ = place_on_tags({int(tag_id): np.asarray(offset, dtype=np.float64)}, tags.world_T_tag, tags.sizes)
        from vispose.project.refine.placement import search_on_tag  # then the orientation search

        placed = search_on_tag(
            self.project, self.session.inputs, sel, T, int(tag_id), tags, renderer=self._refine_renderer()
        )
        self._move(sel, placed.world_T_obj, f"place on tag {tag_id}")
        self.say(f"placed {inst.name} {placed.message}")

    # ------------------------------------------------------------------ at a pixel
    def add_at_pixel(self, model: str, pixel_uv: ArrayLike) -> int | None:
        """Add ``model`` under ``pixel_uv`` of the current frame, standing on the nearest tag's
        plane, turned by the orientation search (:mod:`vispose.project.refine.placement`; kept
        only where frames it did not score agree); one undo step."""
        from vispose.project.refine.placement import add_at_click

        if self.world_T_cam() is None:
            self.say(f"frame {self.frame_name()} has no camera pose: step to a posed frame to add here")
            return None
        inputs, tags = self.session.inputs, self.tag_map()
        placed = add_at_click(
            self.project, inputs, model, self.state.frame, pixel_uv, tags, renderer=self._refine_renderer()
        )
        iid = self.add_object(model, placed.world_T_obj)
        self.say(f"added {self.project.instance(iid).name} {placed.message}")
        return iid

    # ------------------------------------------------------------------ from clicks
    def start_click_placement(self) -> None:
        """Begin collecting point pairs for the selection (focus view: model, viewport: image)."""
        sel = self._need_selection()
        if sel is None:
            return
        self.state.place = ClickPlacement(sel)
        self.say("click a model point in the focus view, then the same point in the image (>= 4 pairs)")

    def cancel_click_placement(self) -> None:
        self.state.place = None

    def pick_model_point(self, point_obj: ArrayLike) -> None:
        """The model point (object frame, metres) of the next pair."""
        p = self.state.place
        if p is None:
            return
        p.pending_obj = np.asarray(point_obj, dtype=np.float64).reshape(3)

    def pick_image_point(self, pixel_uv: ArrayLike) -> None:
        """The image pixel of the pending model point, in the current frame."""
        p = self.state.place
        if p is None or p.pending_obj is None:
            self.say("click the model point in the focus view first")
            return
        point_obj = np.asarray(p.pending_obj, dtype=np.float64).reshape(3)
        p.clicks.append(Click(self.frame_name(), np.asarray(pixel_uv, dtype=np.float64).reshape(2), point_obj))
        p.pending_obj = None
        p.residuals_px = None
        self.say(f"{len(p.clicks)} point pairs" + ("" if len(p.clicks) >= 4 else f" ({4 - len(p.clicks)} more needed)"))

    def place_from_clicks(self, clicks: list[Click] | None = None) -> F64 | None:
        """Solve the selection's pose from the pairs (or ``clicks``) over every clicked frame;
        one undo step. Returns each click's residual (pixels)."""
        p = self.state.place
        sel = p.object_id if p is not None else self._need_selection()
        pairs = clicks if clicks is not None else (p.clicks if p is not None else [])
        if sel is None or self._locked(sel):
            return None
        fit = solve_from_clicks(
            self.session.camera,
            pairs,
            self.session.inputs.poses_by_name(),
            initial_world_T_obj=self.project.instance(sel).world_T_obj,
        )
        unc, warning = self._click_uncertainty(sel, fit)
        self._move(sel, fit.world_T_obj, "place from points", unc)
        if p is not None:
            p.residuals_px = fit.residuals_px
            p.depth_warning = warning or ""
        self.say(
            f"placed from {len(pairs)} points: residual RMS {fit.rms_px:.2f} px, worst {np.nanmax(fit.residuals_px):.2f} px; "
            + (warning or f"label {unc.text()}")
        )
        return fit.residuals_px

    def _click_uncertainty(self, sel: int, fit: Any) -> tuple[Any, str | None]:
        """The click solve's label uncertainty and its depth warning (None: depth is held), as
        ``vispose project place`` prints them."""
        from vispose.project.uncertainty import click_label_uncertainty

        bounds = self.session.mesh(self.project.instance(sel).model).bounds
        return click_label_uncertainty(self.session.inputs, fit, self.session.inputs.poses_by_name(), bounds)

    # ------------------------------------------------------------------ refine
    def _refine_renderer(self) -> Any:
        """The renderer refinement draws with (None: a headless one of its own)."""
        return None

    def refine_selected(self, frames: int | None = None) -> Any:
        """Align the selection's outline with the image edges over K frames (one undo step)."""
        from vispose.project.refine import ProjectRefiner, RefineOptions

        sel = self._need_selection()
        if sel is None or self._locked(sel):
            return None
        k = int(frames if frames is not None else self.state.refine_frames)
        refiner = ProjectRefiner(
            self.project,
            self.session.inputs,
            RefineOptions(frames=k),
            renderer=self._refine_renderer(),
        )
        try:
            res = refiner.refine(sel)
            moved = res.kept and (res.moved_m or res.turned_rad)
            unc = measure_object(refiner, sel, res.world_T_obj, k)[1] if moved else None
        finally:
            refiner.close()
        if not res.kept:  # the acceptance test failed: the pose stays (vispose.project.refine.accept)
            self.say(f"refine {self.project.instance(sel).name}: {res.check}")
            return res
        body = self.project.instance(sel).body
        if body is None:
            self._move(sel, res.world_T_obj, "refine", unc)
        else:  # the fit is of body_T_obj: one undo step, as seen in a frame it fitted
            frame = res.frames[0]
            world_T_body = self.project.world_T_body(body, frame)
            assert world_T_body is not None  # refine fits only frames where its body is posed
            before = self.project.world_T_obj(sel, frame)
            after = world_T_body @ res.world_T_obj
            self.session.apply(
                SetPose(sel, np.array(before), after, label="refine", frame=frame, after_uncertainty=unc)
            )  # unc: of body_T_obj, in the body's frame (refine's fit of a mounted object)
        self.state.consistency.pop(sel, None)  # measured again in the background
        self.say(
            f"refined {self.project.instance(sel).name} over {len(res.frames)} frames: moved {1000 * res.moved_m:.1f} mm, "
            f"turned {math.degrees(res.turned_rad):.2f} deg; outline-to-edge {res.score_before_px:.2f} -> {res.score_px:.2f} px; "
            + res.check
        )
        return res

    def measure_consistency(self, instance_id: int | None = None, frames: int | None = None) -> Any:
        """The consistency figure of an object (default: the selection) over the depth check's N
        frames, now (:mod:`vispose.project.refine.consistency`; the annotator also measures the
        selection in the background after each edit); shown in the Objects and Depth panels."""
        from vispose.project.refine import ProjectRefiner

        sel = instance_id if instance_id is not None else self._need_selection()
        if sel is None:
            return None
        k = int(frames if frames is not None else self.state.depth_frames)
        T = np.array(self.project.instance(sel).pose)  # a mounted object: body_T_obj, measured per frame
        refiner = ProjectRefiner(self.project, self.session.inputs, renderer=self._refine_renderer())
        try:
            fig, unc = measure_object(refiner, sel, T, k)
        finally:
            refiner.close()
        self.state.consistency[sel] = MeasuredConsistency(fig, unc, T, k)
        self.say(f"{self.project.instance(sel).name}: {fig.text()}")
        return fig

    def toggle_lock(self) -> None:
        """Lock / unlock the selection against edits (keys, drags, placement, refine)."""
        sel = self._need_selection()
        if sel is None:
            return
        lock = not self.project.instance(sel).locked
        self.session.apply(SetLocked(sel, lock))
        self.say(f"{'locked' if lock else 'unlocked'} {self.project.instance(sel).name}")


__all__ = ["PlaceActions"]
