"""The one explicit GUI state object of the annotator.

:class:`GuiState` holds *how* the user looks at the annotation project (current frame,
selection, zoom, display modes, step sizes, playback, open panels, pending prompts). It never
holds annotation data: object poses, names, categories and flags live in the project
(:mod:`vispose.project`) and change only through the command stack (:mod:`vispose.gui.commands`).
Panels and the renderer read this state; actions of :class:`vispose.gui.app.AnnotatorApp`
change it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

from vispose.gui.editing import EDIT_FRAMES, EditFrame, FieldFrame
from vispose.render.objects import OBJECT_PALETTE, object_colour
from vispose.typing import F64

RenderMode = Literal["solid", "wireframe", "outline", "textured"]
RENDER_MODES: tuple[RenderMode, ...] = ("outline", "solid", "wireframe", "textured")
EnhanceMode = Literal["none", "stretch", "clahe"]
ENHANCE_MODES: tuple[EnhanceMode, ...] = ("none", "stretch", "clahe")

#: Distinct object colours (B, G, R floats), cycled by object id: the renderer's one palette.
PALETTE: tuple[tuple[float, float, float], ...] = OBJECT_PALETTE


def object_color(object_id: int) -> tuple[float, float, float]:
    """The display colour (B, G, R) of an object id (as ``vispose render`` and the contact sheet)."""
    return object_colour(object_id)


@dataclass
class ObjectDisplay:
    """How one object instance is drawn (display only, never exported)."""

    mode: RenderMode = "outline"
    alpha: float = 0.8
    visible: bool = True


@dataclass
class Enhancement:
    """Display-only image enhancement; exported data never sees it."""

    mode: EnhanceMode = "none"
    gamma: float = 1.0
    clahe_clip: float = 2.0

    def key(self) -> tuple[str, float, float]:
        return (self.mode, round(self.gamma, 4), round(self.clahe_clip, 4))


@dataclass
class ViewState:
    """Zoom and pan of the main viewport and what it overlays.

    ``zoom`` is screen pixels per image pixel; ``center_uv`` the image pixel shown at the centre
    of the viewport; ``fit`` keeps the whole image in view (until the user zooms or pans).
    """

    zoom: float = 0.5
    center_uv: tuple[float, float] = (0.0, 0.0)
    fit: bool = True
    show_models: bool = True
    show_boxes: bool = False
    show_tags: bool = True
    follow: bool = True  # when zoomed, keep the selected object in view across frames
    enhancement: Enhancement = field(default_factory=Enhancement)


@dataclass
class EditSettings:
    """Step sizes and the frame nudges are expressed in."""

    frame: EditFrame = "camera"
    fine: bool = False
    coarse_translation: float = 0.01  # metres
    fine_translation: float = 0.001
    coarse_rotation: float = math.radians(5.0)  # radians (degrees only in the UI)
    fine_rotation: float = math.radians(0.5)
    field_frame: FieldFrame = "world"

    @property
    def translation_step(self) -> float:
        return self.fine_translation if self.fine else self.coarse_translation

    @property
    def rotation_step(self) -> float:
        return self.fine_rotation if self.fine else self.coarse_rotation

    def cycle_frame(self) -> EditFrame:
        self.frame = EDIT_FRAMES[(EDIT_FRAMES.index(self.frame) + 1) % len(EDIT_FRAMES)]
        return self.frame


@dataclass
class PlaybackState:
    playing: bool = False
    fps: float = 10.0
    loop: bool = True


@dataclass
class ContactSheetState:
    """Frames of the contact sheet: ``count`` spread automatically, plus ``pinned`` ones."""

    count: int = 6
    pinned: list[int] = field(default_factory=list)
    auto: bool = True
    thumb_width: int = 320


@dataclass(eq=False)
class DragState:
    """A mouse gesture in the viewport in progress (start pose kept for exact, drift-free edits).

    Compared by identity: the drag itself is the undo ``gesture`` token of its pose commands."""

    kind: Literal["translate", "rotate", "roll", "pan"]
    start_screen: tuple[float, float]
    start_world_T_obj: F64 | None = None  # (4, 4)
    object_id: int | None = None
    start_center: tuple[float, float] = (0.0, 0.0)  # view centre at the start of a pan
    moved: bool = False


@dataclass
class ClickPlacement:
    """Point pairs being collected to place ``object_id`` from correspondences: each click pairs
    a model point (object frame, picked in the focus view) with a pixel of a frame."""

    object_id: int
    clicks: list = field(default_factory=list)  # vispose.project.placing.Click
    pending_obj: F64 | None = None  # (3,) model point waiting for its image point
    residuals_px: F64 | None = None  # (N,) after a solve
    depth_warning: str = ""  # after a solve that leaves the depth weakly held


@dataclass
class MeasuredConsistency:
    """An object's consistency figure (a :class:`vispose.project.refine.consistency.Consistency`,
    or the error measuring it) and its outline fit's label uncertainty (a
    :class:`vispose.project.uncertainty.PoseUncertainty` or None), as measured at ``world_T_obj``
    over ``frames`` views: stale once the object's pose differs (:meth:`stale`)."""

    figure: object
    uncertainty: object
    world_T_obj: object  # (4, 4) ndarray
    frames: int

    def stale(self, world_T_obj: object) -> bool:
        import numpy as np

        return not np.array_equal(np.asarray(self.world_T_obj), np.asarray(world_T_obj))


@dataclass
class Prompt:
    """A modal question the GUI is waiting on (recovery after a crash, unsaved changes on quit)."""

    kind: Literal["recover", "quit", "error", "info"]
    message: str


@dataclass
class GuiState:
    """Everything the GUI shows and how; never annotation data (see the module docstring)."""

    frame: int = 0
    selected: int | None = None
    view: ViewState = field(default_factory=ViewState)
    display: dict[int, ObjectDisplay] = field(default_factory=dict)
    edit: EditSettings = field(default_factory=EditSettings)
    playback: PlaybackState = field(default_factory=PlaybackState)
    contact: ContactSheetState = field(default_factory=ContactSheetState)
    panels: dict[str, bool] = field(
        default_factory=lambda: {
            "focus": True,
            "objects": True,
            "pose": True,
            "contact": True,
            "depth": True,
            "timeline": True,
            "review": True,
            "help": False,
        }
    )
    raise_panels: list[str] = field(default_factory=list)  # panels to bring to the front next frame
    drag: DragState | None = None
    prompt: Prompt | None = None
    status: str = ""
    status_time: float = 0.0  # time.monotonic() of the last message
    focus_zoom: float = 1.0  # focus view magnification over the automatic framing
    should_close: bool = False
    place: ClickPlacement | None = None  # placing from point pairs in progress
    add_model: str | None = None  # "Add at click": the next viewport click adds this model
    refine_frames: int = 8  # K frames of Refine
    depth_frames: int = 6  # N views of the depth check
    consistency: dict[int, MeasuredConsistency] = field(default_factory=dict)  # object -> its last figure
    auto_measure: bool = True  # measure the selection's figure again in the background after an edit

    def display_of(self, object_id: int) -> ObjectDisplay:
        """The display settings of an object (created with defaults on first use)."""
        d = self.display.get(object_id)
        if d is None:
            d = self.display[object_id] = ObjectDisplay()
        return d

    def display_key(self) -> tuple[object, ...]:
        """A hashable summary of everything that changes how models are drawn (for caches)."""
        disp = tuple(sorted((k, v.mode, round(v.alpha, 3), v.visible) for k, v in self.display.items()))
        return (self.view.show_models, self.view.show_boxes, self.selected, disp)


__all__ = [
    "ENHANCE_MODES",
    "PALETTE",
    "RENDER_MODES",
    "ClickPlacement",
    "ContactSheetState",
    "DragState",
    "EditSettings",
    "Enhancement",
    "EnhanceMode",
    "GuiState",
    "MeasuredConsistency",
    "ObjectDisplay",
    "PlaybackState",
    "Prompt",
    "RenderMode",
    "ViewState",
    "object_color",
]
