"""Tag-SLAM per-frame quality (``quality.csv``) as the project and ``vispose cull`` read it.

Columns (written by ``vispose tagslam``): ``image,n_tags,rms_px,max_px,single_tag,ambiguous,
interpolated,position_sigma_m,rotation_sigma_deg,flag``. Only ``image`` is required here;
``rms_px`` and ``flag`` are used when present (``flag`` empty or ``ok`` means a good frame);
``position_sigma_m`` and ``rotation_sigma_deg`` (the camera pose's marginal sigmas) feed the
label uncertainty (:mod:`vispose.project.uncertainty`), NaN when absent or empty.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from vispose.errors import VisposeError
from vispose.io_utils import read_csv_table

GOOD_FLAGS = ("", "ok", "good")


@dataclass(frozen=True)
class FrameQuality:
    """One row of ``quality.csv`` (``rms_px`` and the sigmas NaN when not given)."""

    image: str
    rms_px: float
    flag: str
    position_sigma_m: float = math.nan
    rotation_sigma_deg: float = math.nan

    @property
    def flagged(self) -> bool:
        """Tag SLAM flagged the frame (``flag`` not empty and not ``ok``)."""
        return self.flag.strip().lower() not in GOOD_FLAGS

    def is_bad(self, max_rms: float | None = None, *, use_flags: bool = True) -> bool:
        """Flagged by tag SLAM (when ``use_flags``), or reprojection RMS above ``max_rms`` px."""
        if use_flags and self.flagged:
            return True
        return max_rms is not None and math.isfinite(self.rms_px) and self.rms_px > max_rms


def load_quality_csv(path: str | Path) -> dict[str, FrameQuality]:
    """``{image: FrameQuality}`` from a tag-SLAM quality file."""
    _, rows = read_csv_table(path, "quality file", required=("image",))
    out: dict[str, FrameQuality] = {}
    for lineno, row in rows:
        image = row.get("image", "")
        if not image:
            raise VisposeError("row has no image name", path=path, line=lineno)
        rms, pos, rot = (
            _number(row, key, path, lineno) for key in ("rms_px", "position_sigma_m", "rotation_sigma_deg")
        )
        out[image] = FrameQuality(image, rms, row.get("flag", ""), pos, rot)
    return out


def _number(row: dict[str, str], key: str, path: str | Path, lineno: int) -> float:
    """The number in column ``key`` of a row (NaN when the column is absent or empty)."""
    text = (row.get(key) or "").strip()
    try:
        return float(text) if text not in ("", "nan", "NaN") else math.nan
    except ValueError:
        raise VisposeError(f"{key} must be a number, got {text!r}", path=path, line=lineno) from None


def bad_frames(quality: dict[str, FrameQuality], max_rms: float | None = None, *, use_flags: bool = True) -> list[str]:
    """Image names the quality file marks bad (see :meth:`FrameQuality.is_bad`)."""
    return [name for name, q in quality.items() if q.is_bad(max_rms, use_flags=use_flags)]
