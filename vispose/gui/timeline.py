"""Timeline logic: the playback clock, flagged-frame navigation, contact-sheet frame choice,
and the background frame prefetcher (no GL, no widgets).

The prefetcher decodes frames ahead of the playhead in a worker thread (OpenCV releases the
GIL while decoding), at reduced resolution while playing and full resolution when paused, and
keeps a small LRU cache so stepping back and forth is instant.
"""

from __future__ import annotations

import os
import sys
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from vispose.gui.viewport import shrink
from vispose.typing import U8


@dataclass
class PlaybackClock:
    """Turns wall-clock time into frame steps at ``fps`` (never more than one step per call,
    so a slow frame drops frames instead of racing to catch up)."""

    fps: float = 10.0
    _next_due: float | None = None

    def start(self, now: float) -> None:
        self._next_due = now + 1.0 / max(self.fps, 1e-3)

    def stop(self) -> None:
        self._next_due = None

    @property
    def running(self) -> bool:
        return self._next_due is not None

    def due(self, now: float) -> bool:
        """True when the next frame should be shown now (then schedules the one after)."""
        if self._next_due is None or now < self._next_due:
            return False
        period = 1.0 / max(self.fps, 1e-3)
        self._next_due += period
        if self._next_due < now:  # fell behind: re-anchor rather than burst
            self._next_due = now + period
        return True

    def time_to_next(self, now: float) -> float:
        return 0.0 if self._next_due is None else max(0.0, self._next_due - now)


def pacing_wait(time_to_next: float, frame_time: float) -> float:
    """Seconds the interactive loop should wait before drawing its next frame while playing.

    When the next playback step falls due before another frame could be drawn
    (``time_to_next <= frame_time``, the last frame's drawing time), wait for it, so that the
    step reaches the screen one frame time after it is due every time; otherwise draw now
    (0: the interface keeps answering input)."""
    return time_to_next if 0.0 < time_to_next <= frame_time else 0.0


def step_frame(current: int, delta: int, n_frames: int, *, loop: bool = False) -> int:
    """Frame index after stepping ``delta`` frames (clamped, or wrapped with ``loop``)."""
    if n_frames <= 0:
        return 0
    nxt = current + delta
    if loop:
        return nxt % n_frames
    return int(min(max(nxt, 0), n_frames - 1))


def next_flagged(flags: Sequence[bool], current: int, direction: int = 1) -> int | None:
    """Index of the next (``direction=1``) or previous (``-1``) flagged frame, wrapping; None if none."""
    n = len(flags)
    if n == 0:
        return None
    for k in range(1, n + 1):
        i = (current + direction * k) % n
        if flags[i]:
            return i
    return None


def spread_frames(candidates: Sequence[int], count: int) -> list[int]:
    """``count`` frames spread evenly over ``candidates`` (sorted, distinct), ends included."""
    cand = sorted(set(int(c) for c in candidates))
    if count <= 0 or not cand:
        return []
    if count >= len(cand):
        return cand
    if count == 1:
        return [cand[len(cand) // 2]]
    pos = np.round(np.linspace(0, len(cand) - 1, count)).astype(int)
    return [cand[p] for p in dict.fromkeys(pos.tolist())]


def thumbnail_layout(
    avail: float, n: int, max_width: int, *, spacing: float, padding: float, min_width: int = 96
) -> tuple[int, int]:
    """Columns and thumbnail width (pixels) for ``n`` thumbnails in a row ``avail`` pixels wide.

    Each thumbnail is a button: ``width + 2 * padding`` wide, ``spacing`` apart. The row fits in
    ``avail`` (the last thumbnail is not clipped) whenever one thumbnail of ``min_width`` does:
    ``cols * (width + 2 * padding) + (cols - 1) * spacing <= avail``.
    """
    slot = min_width + 2 * padding
    cols = max(1, min(max(n, 1), int((avail + spacing) // (slot + spacing))))
    width = int((avail - (cols - 1) * spacing) / cols - 2 * padding)
    return cols, max(min_width, min(int(max_width), width))


def contact_sheet_frames(posed: Sequence[int], count: int, pinned: Sequence[int], auto: bool = True) -> list[int]:
    """Frames of the contact sheet: pinned frames first, then (``auto``) frames spread over the
    posed ones until ``count`` are shown; sorted by index."""
    chosen = list(dict.fromkeys(int(p) for p in pinned))
    if auto and len(chosen) < count:
        rest = [p for p in posed if p not in chosen]
        chosen += spread_frames(rest, count - len(chosen))
    return sorted(chosen)


def suggested_outliers(
    rms_px: Sequence[float | None], single_tag: Sequence[bool], rms_threshold: float = 2.0
) -> list[bool]:
    """Frames worth a look: reprojection RMS above ``rms_threshold`` pixels or a single tag seen."""
    out = []
    for rms, single in zip(rms_px, single_tag):
        high = rms is not None and np.isfinite(rms) and rms > rms_threshold
        out.append(bool(high or single))
    return out


# ---------------------------------------------------------------------------------------------
# Background prefetch
# ---------------------------------------------------------------------------------------------


def reduce_image(image: U8, scale: float) -> U8:
    """``image`` resized by ``scale`` for display (:func:`vispose.gui.viewport.shrink`);
    ``scale >= 1`` returns it unchanged."""
    if scale >= 1.0:
        return image
    h, w = image.shape[:2]
    return shrink(image, (max(1, round(w * scale)), max(1, round(h * scale))))


#: How much the decoding thread defers to the others (a nice increment, Linux only).
DECODE_NICENESS = 10


def _lower_priority() -> None:
    """Let the calling (decoding) thread yield the CPU to the window's thread: on a machine
    with few cores a decode running beside a frame being drawn otherwise delays that frame
    (the frame it prepares is not due yet). Linux gives each thread its own nice value; other
    systems keep the default (there ``setpriority`` would name a process, not the thread)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + DECODE_NICENESS)
    except OSError:  # not permitted here: decoding still works, only without the preference
        pass


class FramePrefetcher:
    """Decodes frames in a background thread into an LRU cache keyed by ``(index, scale)``.

    ``decode(index) -> BGR uint8`` reads one full-resolution frame (e.g.
    :meth:`vispose.sequence.ImageSequence.read`). ``request(index, scale)`` asks for a frame
    now; ``prefetch(indices, scale)`` queues frames ahead; ``get(index, scale)`` returns the
    cached frame or None. A full-resolution frame in the cache also serves reduced requests, and
    a reduced request for a frame whose full resolution is cached is resized, not decoded again.
    Decode errors are kept (``error(index)``) instead of killing the thread.
    """

    def __init__(self, decode: Callable[[int], U8], capacity: int = 24) -> None:
        self._decode = decode
        self._capacity = max(2, int(capacity))
        self._cache: OrderedDict[tuple[int, float], U8] = OrderedDict()
        self._errors: dict[int, str] = {}
        self._urgent: list[tuple[int, float]] = []
        self._queue: list[tuple[int, float]] = []
        self._cond = threading.Condition()
        self._stop = False
        #: Called from the worker thread when a requested frame (not a prefetch ahead) is
        #: cached or failed: the window's loop, which sleeps while idle, draws it at once.
        self.on_ready: Callable[[], None] | None = None
        self._working: tuple[int, float] | None = None  # the key the worker is producing
        self._thread = threading.Thread(target=self._work, name="vispose-prefetch", daemon=True)
        self._thread.start()
        self.decoded = 0  # frames decoded so far (for the bench and tests)

    # -- main thread ---------------------------------------------------------------------
    def get(self, index: int, scale: float = 1.0) -> U8 | None:
        with self._cond:
            img = self._cache.get((index, scale))
            if img is not None:
                self._cache.move_to_end((index, scale))
                return img
            if scale < 1.0:
                full = self._cache.get((index, 1.0))
                if full is not None:
                    return full
            return None

    def request(self, index: int, scale: float = 1.0, *, low: bool = False) -> U8 | None:
        """Cached frame now, or None after queueing it: at the head of the urgent queue (the last
        request is served first), or with ``low`` after the other requests (thumbnails)."""
        img = self.get(index, scale)
        if img is None:
            self._enqueue((index, scale), low)
        return img

    def _enqueue(self, key: tuple[int, float], low: bool) -> None:
        with self._cond:
            if low:
                if key not in self._urgent:
                    self._urgent.append(key)
            else:
                if key in self._urgent:
                    self._urgent.remove(key)
                self._urgent.insert(0, key)
            del self._urgent[32:]
            self._cond.notify()

    def scaled(self, index: int, scale: float) -> U8 | None:
        """The frame at exactly ``scale`` now: cached, or reduced here from the cached full
        resolution (and cached, so the worker does not reduce it again); None when neither is
        cached. What a view showing a frame at ``scale`` wants the moment the full resolution
        arrives: one reduction instead of each consumer resizing the full frame."""
        key = (index, scale)
        with self._cond:
            # the worker reducing it already: wait for that (a second reduction beside it
            # would take the core it needs)
            self._cond.wait_for(lambda: self._working != key, timeout=5.0)
            img = self._cache.get(key)
            full = self._cache.get((index, 1.0)) if img is None and scale < 1.0 else None
            if img is None and full is not None and key in self._urgent:
                self._urgent.remove(key)  # done here instead
        if img is not None or full is None:
            return img
        img = reduce_image(full, scale)
        with self._cond:
            self._cache[(index, scale)] = img
            while len(self._cache) > self._capacity:
                self._cache.popitem(last=False)
            self._cond.notify_all()
        return img

    def peek(self, index: int) -> U8 | None:
        """The full-resolution frame if it is cached (None otherwise), without touching the
        cache's order or queueing a decode: what another reader of the frames (the background
        consistency measure) takes instead of decoding it again."""
        with self._cond:
            return self._cache.get((index, 1.0))

    def best(self, index: int) -> U8 | None:
        """The highest-resolution cached copy of a frame (None when none is cached)."""
        with self._cond:
            found = [(k[1], img) for k, img in self._cache.items() if k[0] == index]
        return max(found, key=lambda t: t[0])[1] if found else None

    def prefetch(self, indices: Sequence[int], scale: float | Sequence[float] = 1.0) -> None:
        """Queue frames to decode when no request is waiting (replaces the previous prefetch list).
        With several scales each frame is queued at each (a larger scale first serves the others)."""
        scales = [scale] if isinstance(scale, (int, float)) else list(scale)
        with self._cond:
            wanted = [(int(i), float(s)) for i in indices for s in scales]
            self._queue = [k for k in wanted if k not in self._cache and k not in self._urgent]
            self._cond.notify()

    def wait_for(self, index: int, scale: float = 1.0, timeout: float = 5.0, *, exact: bool = False) -> U8 | None:
        """Block until the frame is decoded (or failed, or ``timeout``). A reduced request is
        served by the full resolution once that is cached; with ``exact``, only by the copy at
        exactly ``scale`` (what a view showing it uses: a prefetch at that scale is complete)."""
        img = self.request(index, scale)
        if exact and img is not None and self.get_unlocked(index, scale, exact) is None:
            self._enqueue((index, scale), False)  # served by the full resolution: reduce it
            img = None
        if img is not None:
            return img
        with self._cond:
            self._cond.wait_for(
                lambda: self.get_unlocked(index, scale, exact) is not None or index in self._errors, timeout=timeout
            )
            return self.get_unlocked(index, scale, exact)

    def get_unlocked(self, index: int, scale: float, exact: bool = False) -> U8 | None:
        img = self._cache.get((index, scale))
        if img is None and scale < 1.0 and not exact:
            img = self._cache.get((index, 1.0))
        return img

    def error(self, index: int) -> str | None:
        with self._cond:
            return self._errors.get(index)

    def pending(self) -> int:
        with self._cond:
            return len(self._urgent) + len(self._queue)

    def close(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        self._thread.join(timeout=5.0)

    # -- worker thread -------------------------------------------------------------------
    def _work(self) -> None:
        _lower_priority()
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stop or bool(self._urgent) or bool(self._queue))
                if self._stop:
                    return
                asked = bool(self._urgent)  # a view waits for it (not a prefetch ahead)
                key = self._urgent.pop(0) if asked else self._queue.pop(0)
                if key in self._cache:
                    continue
                self._working = key
            try:
                self._produce(key, asked)
            finally:
                with self._cond:
                    self._working = None
                    self._cond.notify_all()

    def _produce(self, key: tuple[int, float], asked: bool) -> None:
        """Decode (or reduce the cached full resolution of) one frame into the cache; a
        failure is kept for :meth:`error`."""
        index, scale = key
        with self._cond:
            full = self._cache.get((index, 1.0))
        try:
            img = reduce_image(full if full is not None else self._decode(index), scale)
        except Exception as exc:  # kept for the GUI to show; the thread lives on
            with self._cond:
                self._errors[index] = str(exc)
                self._cond.notify_all()
            self._wake(asked)
            return
        with self._cond:
            self._cache[key] = img
            self._cache.move_to_end(key)
            while len(self._cache) > self._capacity:
                self._cache.popitem(last=False)
            self.decoded += 1
            self._cond.notify_all()
        self._wake(asked)

    def _wake(self, asked: bool) -> None:
        callback = self.on_ready
        if asked and callback is not None:
            callback()


__all__ = [
    "FramePrefetcher",
    "PlaybackClock",
    "contact_sheet_frames",
    "next_flagged",
    "reduce_image",
    "spread_frames",
    "step_frame",
    "suggested_outliers",
]
