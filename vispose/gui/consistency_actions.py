"""The consistency figure in the annotator (a mixin of :class:`~vispose.gui.actions.Actions`):
stale the moment the object moves, measured again in the background
(:class:`~vispose.gui.consistency_worker.ConsistencyWorker`) once its pose has stayed put for
:data:`~vispose.gui.consistency_worker.MEASURE_DELAY_S`; what the panels show of it."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from vispose.gui.consistency_worker import MEASURE_DELAY_S, ConsistencyWorker, describe
from vispose.gui.state import GuiState, MeasuredConsistency

if TYPE_CHECKING:
    from vispose.gui.session import Session
    from vispose.project import AnnotationProject


class ConsistencyActions:
    """Background measuring over ``self.session`` and ``self.state``."""

    session: Session
    state: GuiState
    if TYPE_CHECKING:  # provided by Actions (a definition here would shadow it at run time)

        @property
        def project(self) -> AnnotationProject: ...

    def consistency_worker(self) -> ConsistencyWorker:
        """The worker thread (started at the first request)."""
        w = self.__dict__.get("_consistency_worker")
        if w is None:
            w = self.__dict__["_consistency_worker"] = ConsistencyWorker(self.session.inputs, self.session.read_frame)
            wake = getattr(self, "_wake_loop", None)
            w.on_ready = wake
        return w

    def close_consistency_worker(self) -> None:
        w = self.__dict__.pop("_consistency_worker", None)
        if w is not None:
            w.close()

    def consistency_measuring(self) -> bool:
        """Whether a figure is being measured in the background now."""
        w = self.__dict__.get("_consistency_worker")
        return w is not None and w.measuring()

    def consistency_tick(self, now: float | None = None) -> bool:
        """Take finished measurements, and ask for one of the selection when its figure is stale
        and its pose has stayed put for ``MEASURE_DELAY_S`` (called every GUI frame); True when
        a figure changed."""
        now = time.monotonic() if now is None else now
        changed = False
        w = self.__dict__.get("_consistency_worker")
        if w is not None:
            for oid, T, k, fig, unc in w.results():
                if oid in self.project.instances:
                    self.state.consistency[oid] = MeasuredConsistency(fig, unc, T, k)
                    changed = True
        sel = self.state.selected
        if not self.state.auto_measure or sel is None or sel not in self.project.instances:
            return changed
        T = np.array(self.project.instance(sel).pose)  # a mounted object: body_T_obj, measured per frame
        k = int(self.state.depth_frames)
        m = self.measured(sel)
        if m is not None and not m.stale(T) and m.frames == k:
            return changed
        key = (sel, T.tobytes(), k)
        if self.__dict__.get("_measure_key") != key:  # the pose moved: wait until it stays put
            self.__dict__["_measure_key"], self.__dict__["_measure_since"] = key, now
            return changed
        if now - self.__dict__["_measure_since"] >= MEASURE_DELAY_S:
            worker = self.consistency_worker()
            if not worker.busy_with(sel, T, k):
                worker.submit(sel, self.project.copy(), T, k)
        return changed

    def measured(self, instance_id: int) -> MeasuredConsistency | None:
        """The object's last measured figure (None: not measured)."""
        m = self.state.consistency.get(instance_id)
        return m if isinstance(m, MeasuredConsistency) else None

    def consistency_lines(self, instance_id: int) -> tuple[str, str, bool]:
        """The figure's line, the label uncertainty's line and whether they are stale (the pose
        moved since they were measured), for the panels."""
        m = self.measured(instance_id)
        if m is None:
            return "consistency: not measured yet", "uncertainty: -", True
        stale = m.stale(self.project.instance(instance_id).pose)
        unc = self.project.instance(instance_id).uncertainty
        if unc is not None:  # the fit that placed it (clicks, refine) knows best
            u_line = f"uncertainty ({unc.source}): {unc.text()}"
        elif m.uncertainty is not None:
            u_line = f"uncertainty (edges): {m.uncertainty.text()}"  # type: ignore[attr-defined]
        elif getattr(m.figure, "in_view", False):
            u_line = "uncertainty: not given while the outline does not lie on the image's edges (consistency off)"
        else:
            u_line = "uncertainty: -"
        return f"consistency: {describe(m.figure)}", u_line, stale


__all__ = ["ConsistencyActions"]
