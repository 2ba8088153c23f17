"""Headless export of annotation projects: COCO 6D, per-annotation masks, BOP.

``export_coco(project, out_path, masks_dir=None, bop_dir=None, min_visibility=0.1, workers=1)``
is a pure function of the project (never of widgets); see ``docs/format.md``.
"""

from vispose.export.coco import COCO_FORMAT_VERSION, ExportSummary, export_coco
from vispose.export.frame import FrameObject, ObjectRecord, annotate_frame, mask_box, rle_from_crop

__all__ = [
    "COCO_FORMAT_VERSION",
    "ExportSummary",
    "FrameObject",
    "ObjectRecord",
    "annotate_frame",
    "export_coco",
    "mask_box",
    "rle_from_crop",
]
