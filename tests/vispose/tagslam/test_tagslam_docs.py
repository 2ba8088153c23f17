"""docs/tagslam.md ("Coming from TagSLAM") lists every TagSLAM key the config reader uses, each in
its parameter table as supported, different or not supported (issue #26's done-when)."""

from __future__ import annotations

import re
from pathlib import Path

from vispose.tagslam.tagslam_config import BODY_KEYS_USED, TOP_KEYS_USED, USED_PARAMETERS

DOC = Path(__file__).resolve().parents[3] / "docs" / "tagslam.md"


def _table_keys(text: str) -> set[str]:
    """The backticked names in the first column of the parameter tables' rows."""
    start = text.index("### Every TagSLAM parameter")
    end = text.index("\n### ", start + 1)
    rows = [ln for ln in text[start:end].splitlines() if ln.startswith("| ") and not ln.startswith("|---")]
    return {tok.rstrip(":") for row in rows for tok in re.findall(r"`([^`]+)`", row.split(" | ")[0])}


def test_every_key_the_reader_uses_has_its_row() -> None:
    keys = _table_keys(DOC.read_text(encoding="utf-8"))
    missing = sorted((set(USED_PARAMETERS) | BODY_KEYS_USED | TOP_KEYS_USED) - keys - {"tagslam_parameters"})
    assert not missing, f"docs/tagslam.md has no parameter-table row for: {', '.join(missing)}"


def test_the_rows_are_read_from_the_first_column() -> None:
    text = "### Every TagSLAM parameter\n| `a`, `b` (`c`) | supported: `d` |\n|---|---|\n\n### next\n"
    assert _table_keys(text) == {"a", "b", "c"}
