"""The VisPose desktop annotator (glfw window, moderngl rendering, imgui-bundle panels).

Layout of the package, one concern per module:

* :mod:`~vispose.gui.state`: the one explicit GUI state object (:class:`GuiState`); it holds
  what the user looks at and how, never annotation data.
* :mod:`~vispose.gui.session`: the project being edited, its opened inputs, the undo stack,
  autosave and the frame prefetcher.
* :mod:`~vispose.gui.actions` (+ :mod:`~vispose.gui.view_actions`): every action as a method.
* :mod:`~vispose.gui.commands`: the undo/redo stack; every edit of the annotation project goes
  through a :class:`~vispose.gui.commands.Command`.
* :mod:`~vispose.gui.editing`: pose-editing math (nudges in camera/object/world frames, drags,
  wheel, typed fields), pure numpy.
* :mod:`~vispose.gui.viewport`: zoom/pan transform and the display-only image enhancement.
* :mod:`~vispose.gui.picking`: id-buffer picking.
* :mod:`~vispose.gui.timeline`: playback clock, flagged-frame navigation and the background
  frame prefetcher.
* :mod:`~vispose.gui.autosave`: atomic autosave, recovery file, crash recovery.
* :mod:`~vispose.gui.tag_overlay`: tag-SLAM corners and their reprojection.
* :mod:`~vispose.gui.scene`: GL textures, the model composite, id-buffer picking.
* :mod:`~vispose.gui.focus_view`: the virtual perspective view and its ImGuizmo gizmo.
* :mod:`~vispose.gui.shortcuts`: the key bindings (the help panel lists them from here).
* :mod:`~vispose.gui.panels`: one function per panel, each a function of the application state.
* :mod:`~vispose.gui.app`: the glfw window and main loop; :class:`~vispose.gui.app.AnnotatorApp`
  exposes every action as a method so that scripts and tests can drive it.

Only :mod:`~vispose.gui.app`, :mod:`~vispose.gui.scene`, :mod:`~vispose.gui.focus_view` (its
panel) and the panels use GL or imgui; the rest is plain Python, tested without a display.
"""
