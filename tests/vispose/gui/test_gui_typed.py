"""The panels are typed (#27): every ``app`` parameter of the panels and the focus view is a
:class:`vispose.gui.panel_app.PanelApp`, and the annotator has every member of it (mypy checks
the types where the app hands itself to the panels; this checks nothing is only declared)."""

from __future__ import annotations

import ast
from pathlib import Path

from gui_fixtures import make_sequence

import vispose.gui
from vispose.gui.panel_app import PanelApp

GUI = Path(vispose.gui.__file__).parent


def test_every_panel_takes_a_panel_app():
    files = sorted((GUI / "panels").glob("*.py")) + [GUI / "focus_view.py"]
    seen, bad = 0, []
    for path in files:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                for arg in node.args.args:
                    if arg.arg == "app":
                        seen += 1
                        if arg.annotation is None or ast.unparse(arg.annotation) != "PanelApp":
                            bad.append(f"{path.name}:{node.lineno} {node.name}")
    assert seen >= 31 and not bad, bad


def test_the_annotator_has_every_member_the_panels_use(tmp_path):
    from vispose.gui.app import AnnotatorApp
    from vispose.gui.session import open_session

    seq = make_sequence(tmp_path, n_frames=2, size=(160, 128))
    session = open_session(seq.project)
    try:
        app = AnnotatorApp(session)  # no window: the members exist before it opens
        members = set(PanelApp.__annotations__) | {
            n for n, v in vars(PanelApp).items() if not n.startswith("__") and (callable(v) or isinstance(v, property))
        }
        missing = sorted(m for m in members - {"scene"} if not hasattr(app, m))
        assert len(members) > 30 and not missing, missing
        assert "scene" in vars(app)  # set by open()
    finally:
        session.close()
