"""The consistency figure (and the edge fit's label uncertainty) measured in the background.

The annotator marks an object's figure stale the moment its pose differs from the pose it was
measured at (:class:`vispose.gui.state.MeasuredConsistency`) and, once the pose has stayed put
for :data:`MEASURE_DELAY_S`, asks :class:`ConsistencyWorker` to measure it again: a daemon thread
with its own headless renderer (as the export worker: the window's GL context stays current on
the drawing thread), at a lower priority than drawing (as the frame prefetcher). Only the
latest request is kept: a measurement overtaken by a newer edit is dropped when it ends.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from vispose.gui.timeline import _lower_priority
from vispose.typing import F64, U8

#: A moved object is measured again once its pose has stayed put this long (seconds): just over
#: imgui's key-repeat delay (``io.key_repeat_delay``, 0.275 s), so a held nudge key, whose first
#: repeat comes after that, starts no measurement before it is let go.
MEASURE_DELAY_S = 0.3


class ConsistencyWorker:
    """Measures one object at a time in a thread (see the module docstring). ``inputs``: the
    session's opened inputs (camera, frames, poses, quality); ``read_frame(index)``: the
    full-resolution frame (default: decoded from ``inputs``; the annotator passes
    :meth:`vispose.gui.session.Session.read_frame`, which takes the frames its viewport has
    already decoded)."""

    def __init__(self, inputs: Any, read_frame: Callable[[int], U8] | None = None) -> None:
        self._inputs = inputs
        self._read_frame = read_frame  # None: the refiner decodes the frames itself
        self._cond = threading.Condition()
        self._job: tuple[int, Any, F64, int] | None = None
        self._working: tuple[int, bytes, int] | None = None
        self._results: list[tuple[int, F64, int, Any, Any]] = []
        self._stop = False
        #: Called from the worker thread when a result is ready (the window's loop wakes).
        self.on_ready: Callable[[], None] | None = None
        self._thread: threading.Thread | None = None
        #: (wall, this thread's CPU) seconds of the last measurements (the benchmark reads them)
        self.timings: deque[tuple[float, float]] = deque(maxlen=32)

    # -- main thread ---------------------------------------------------------------------
    def submit(self, object_id: int, project: Any, world_T_obj: F64, frames: int) -> None:
        """Measure ``object_id`` of ``project`` (a copy the caller no longer edits) at
        ``world_T_obj`` over ``frames`` frames, replacing any request not yet started."""
        with self._cond:
            self._job = (int(object_id), project, np.array(world_T_obj, dtype=np.float64), int(frames))
            if self._thread is None:
                self._thread = threading.Thread(target=self._work, name="vispose-consistency", daemon=True)
                self._thread.start()
            self._cond.notify()

    def busy_with(self, object_id: int, world_T_obj: F64, frames: int) -> bool:
        """Whether this measurement is queued or running."""
        key = (int(object_id), np.asarray(world_T_obj, dtype=np.float64).tobytes(), int(frames))
        with self._cond:
            job = self._job
            queued = job is not None and (job[0], job[2].tobytes(), job[3]) == key
            return queued or self._working == key

    def measuring(self) -> bool:
        """Whether any measurement is queued or running."""
        with self._cond:
            return self._job is not None or self._working is not None

    def results(self) -> list[tuple[int, F64, int, Any, Any]]:
        """The finished ``(object_id, world_T_obj, frames, Consistency, PoseUncertainty | None)``."""
        with self._cond:
            out, self._results = self._results, []
            return out

    def wait(self, timeout: float = 30.0) -> bool:
        """Until nothing is queued or running (tests); False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: self._job is None and self._working is None, timeout)

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=10.0)

    # -- worker thread -------------------------------------------------------------------
    def _work(self) -> None:
        from vispose.project.refine.api import ProjectRefiner

        _lower_priority()
        refiner: Any = None
        try:
            while True:
                with self._cond:
                    self._cond.wait_for(lambda: self._stop or self._job is not None)
                    if self._stop:
                        return
                    assert self._job is not None
                    oid, project, T, k = self._job
                    self._job = None
                    self._working = (oid, T.tobytes(), k)
                t0, c0 = time.perf_counter(), time.thread_time()
                try:
                    if refiner is None:
                        # a headless renderer of its own
                        refiner = ProjectRefiner(project, self._inputs, read_frame=self._read_frame)
                    refiner.project = project
                    result = measure_object(refiner, oid, T, k)
                except Exception as exc:  # reported as the figure's error, never kills the thread
                    result = (exc, None)
                with self._cond:
                    self._results.append((oid, T, k, *result))
                    self.timings.append((time.perf_counter() - t0, time.thread_time() - c0))
                    self._working = None
                    self._cond.notify_all()
                if self.on_ready is not None:
                    self.on_ready()
        finally:
            if refiner is not None:
                refiner.close()


def measure_object(refiner: Any, object_id: int, world_T_obj: F64, frames: int) -> tuple[Any, Any]:
    """``(Consistency, PoseUncertainty | None)`` of an object at ``world_T_obj`` over ``frames``
    frames: the figure, and where it is good the label uncertainty of the outline fit there."""
    from vispose.project.refine.consistency import fitted_uncertainty
    from vispose.project.uncertainty import camera_covariances

    return fitted_uncertainty(refiner, object_id, frames, world_T_obj, camera_covariances(refiner.inputs.quality))


def describe(fig: Any) -> str:
    """The figure's line for the panels (an error measuring it, in words)."""
    if isinstance(fig, Exception):
        return f"not measured: {fig}"
    return str(fig.text()) if fig is not None else "-"


__all__ = ["MEASURE_DELAY_S", "ConsistencyWorker", "describe", "measure_object"]
