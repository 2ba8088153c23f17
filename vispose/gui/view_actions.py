"""The annotator's timeline, review and display actions (a mixin of :class:`~vispose.gui.actions.Actions`).

Plain methods, no GL: stepping and playback, flagged-frame navigation, exclusions, contact-sheet
pins, display toggles, and the status line. Review flags are project edits (undoable); display
settings live in :class:`~vispose.gui.state.GuiState`.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

import numpy as np

from vispose.errors import VisposeError
from vispose.gui.commands import SetFrameExcluded, SetObjectExcluded
from vispose.gui.session import Session
from vispose.gui.state import ENHANCE_MODES, RENDER_MODES, GuiState
from vispose.gui.timeline import PlaybackClock, next_flagged, step_frame
from vispose.typing import F64

if TYPE_CHECKING:
    from vispose.project import AnnotationProject

#: Seconds a status message stays in the status bar.
STATUS_SECONDS = 8.0


class ViewActions:
    """Timeline, review and display actions over ``self.session`` and ``self.state``."""

    session: Session
    state: GuiState
    clock: PlaybackClock

    if TYPE_CHECKING:  # provided by Actions (a definition here would shadow it at run time)

        @property
        def project(self) -> AnnotationProject: ...

    def frame_name(self) -> str:
        return self.session.frame_name(self.state.frame)

    def world_T_cam(self) -> F64 | None:
        """Camera pose of the current frame (None for a pose-less frame)."""
        return self.session.world_T_cam(self.state.frame)

    def say(self, message: str) -> None:
        self.state.status = message
        self.state.status_time = time.monotonic()

    def status_message(self, now: float | None = None) -> str:
        """The last message, until :data:`STATUS_SECONDS` have passed (old errors leave the bar)."""
        t = time.monotonic() if now is None else now
        return self.state.status if t - self.state.status_time <= STATUS_SECONDS else ""

    def _need_selection(self) -> int | None:
        sel = self.state.selected
        if sel is None or sel not in self.session.project.instances:
            self.say("select an object first (click it, or pick it in the Objects panel)")
            return None
        return sel

    # ------------------------------------------------------------------ timeline
    def goto(self, index: int) -> None:
        self.state.frame = int(min(max(index, 0), self.session.n_frames - 1))
        self._follow_selection()

    def _follow_selection(self) -> None:
        """When zoomed in with follow on, centre the view on the selected object in this frame."""
        v, sel = self.state.view, self.state.selected
        T_cam = self.world_T_cam()
        if not v.follow or v.fit or sel is None or sel not in self.session.project.instances or T_cam is None:
            return
        world_T_obj = self.session.project.world_T_obj(sel, self.frame_name())
        if world_T_obj is None:  # on a moving body with no pose in this frame
            return
        c = (np.linalg.inv(T_cam) @ world_T_obj)[:3, 3]
        uv, ok = self.session.camera.project_valid(c[None])
        if ok[0]:
            v.center_uv = (float(uv[0, 0]), float(uv[0, 1]))

    def toggle_follow(self) -> None:
        self.state.view.follow = not self.state.view.follow
        self.say(f"follow the selection when zoomed: {'on' if self.state.view.follow else 'off'}")

    def step(self, delta: int) -> None:
        self.goto(step_frame(self.state.frame, delta, self.session.n_frames))

    def play(self, now: float) -> None:
        self.state.playback.playing = True
        self.clock.fps = self.state.playback.fps
        self.clock.start(now)

    def pause(self) -> None:
        self.state.playback.playing = False
        self.clock.stop()

    def toggle_play(self, now: float | None = None) -> None:
        if self.state.playback.playing:
            self.pause()
        else:
            self.play(self.session.clock() if now is None else now)

    def advance_playback(self, now: float) -> bool:
        """Called every loop iteration: steps the frame when due; True if it stepped."""
        if not self.state.playback.playing or not self.clock.due(now):
            return False
        pb = self.state.playback
        nxt = step_frame(self.state.frame, 1, self.session.n_frames, loop=pb.loop)
        if not pb.loop and nxt == self.state.frame:
            self.pause()
            return False
        self.state.frame = nxt
        return True

    def flagged_frames(self) -> list[bool]:
        excl, out = self.session.excluded_flags(), self.session.outlier_flags()
        return [a or b for a, b in zip(excl, out)]

    def jump_flagged(self, direction: int = 1) -> None:
        nxt = next_flagged(self.flagged_frames(), self.state.frame, direction)
        if nxt is None:
            self.say("no flagged frames")
        else:
            self.goto(nxt)

    def jump_outlier(self, direction: int = 1) -> None:
        nxt = next_flagged(self.session.outlier_flags(), self.state.frame, direction)
        if nxt is None:
            self.say("no suggested outliers (no high-RMS or single-tag frames)")
        else:
            self.goto(nxt)

    # ------------------------------------------------------------------ review
    def toggle_frame_excluded(self) -> None:
        name = self.frame_name()
        excluded = self.project.is_frame_excluded(name)
        self.session.apply(SetFrameExcluded(name, not excluded))
        self.say(f"{'included' if excluded else 'excluded'} frame {name}")

    def toggle_object_excluded(self, instance_id: int | None = None) -> None:
        iid = instance_id if instance_id is not None else self._need_selection()
        if iid is None:
            return
        name = self.frame_name()
        excluded = self.project.is_object_excluded(name, iid)
        self.session.apply(SetObjectExcluded(name, iid, not excluded))

    def toggle_pin(self, index: int | None = None) -> None:
        i = self.state.frame if index is None else int(index)
        pins = self.state.contact.pinned
        if i in pins:
            pins.remove(i)
        else:
            pins.append(i)

    # ------------------------------------------------------------------ display
    def toggle_boxes(self) -> None:
        self.state.view.show_boxes = not self.state.view.show_boxes

    def toggle_models(self) -> None:
        self.state.view.show_models = not self.state.view.show_models

    def toggle_tags(self) -> None:
        self.state.view.show_tags = not self.state.view.show_tags

    def set_render_mode(self, instance_id: int, mode: str) -> None:
        if mode not in RENDER_MODES:
            raise VisposeError(f"unknown render mode {mode!r}", hint=f"use one of {', '.join(RENDER_MODES)}")
        self.state.display_of(instance_id).mode = mode  # type: ignore[assignment]

    def cycle_render_mode(self) -> None:
        targets = [self.state.selected] if self.state.selected is not None else sorted(self.project.instances)
        for iid in targets:
            d = self.state.display_of(iid)
            d.mode = RENDER_MODES[(RENDER_MODES.index(d.mode) + 1) % len(RENDER_MODES)]

    def set_alpha(self, instance_id: int, alpha: float) -> None:
        self.state.display_of(instance_id).alpha = float(min(max(alpha, 0.0), 1.0))

    def toggle_visible(self, instance_id: int | None = None) -> None:
        iid = instance_id if instance_id is not None else self._need_selection()
        if iid is not None:
            d = self.state.display_of(iid)
            d.visible = not d.visible

    def cycle_enhancement(self) -> None:
        e = self.state.view.enhancement
        e.mode = ENHANCE_MODES[(ENHANCE_MODES.index(e.mode) + 1) % len(ENHANCE_MODES)]
        self.say(f"display enhancement: {e.mode} (display only)")

    def fit_view(self) -> None:
        self.state.view.fit = True

    def toggle_help(self) -> None:
        on = not self.state.panels.get("help", False)
        self.state.panels["help"] = on
        if on:
            self.state.raise_panels.append("help")

    def show_panel(self, name: str) -> None:
        """Open a panel and bring it to the front (``focus``, ``objects``, ``pose``, ``contact``,
        ``timeline``, ``review``, ``help``)."""
        if name not in self.state.panels:
            raise VisposeError(f"unknown panel {name!r}", hint=f"use one of {', '.join(self.state.panels)}")
        self.state.panels[name] = True
        self.state.raise_panels.append(name)

    def box_vertices(self, model: str, limit: int = 2000) -> F64:
        """At most ``limit`` vertices of a model (object frame), for boxes and the focus view."""
        cache = self.__dict__.setdefault("_box_vertices", {})
        if model not in cache:
            v = np.asarray(self.session.mesh(model).vertices, dtype=np.float64)
            step = max(1, len(v) // limit)
            cache[model] = v[::step]
        return cache[model]

    # ------------------------------------------------------------------ status
    def status_line(self) -> str:
        st, e = self.state, self.state.edit
        sel = st.selected
        inst = self.project.instances.get(sel) if sel is not None else None
        obj = inst.name if inst is not None else "none"
        pose = "" if self.world_T_cam() is not None else " (no pose)"
        step_t = e.fine_translation if e.fine else e.coarse_translation
        step_r = e.fine_rotation if e.fine else e.coarse_rotation
        saved = "unsaved" if self.session.dirty else "saved"
        locked = " (locked)" if inst is not None and inst.locked else ""
        return (
            f"frame {st.frame} / {self.session.n_frames - 1} {self.frame_name()}{pose} | object {obj}{locked} | "
            f"step {step_t * 1000:.1f} mm / {math.degrees(step_r):.2f} deg ({'fine' if e.fine else 'coarse'}) | "
            f"edit frame {e.frame} | {saved}"
        )


__all__ = ["ViewActions"]
