"""Pose metrics of the paper (Tables I-III): translation/orientation errors with symmetries,
ADD / ADD-S, the VOCap area under the accuracy curve, and the result tables."""

from uwhandles.metrics.auc import AUC_MAX_THRESHOLD, accuracy_curve, percent_below, vocap_auc
from uwhandles.metrics.evaluate import (
    ALL,
    ROTATION_THRESHOLDS_DEG,
    TRANSLATION_THRESHOLDS_M,
    InstanceErrors,
    evaluate,
    evaluate_methods,
    model_points,
    summarize,
)
from uwhandles.metrics.pose_errors import AddsIndex, add_error, adds_error, sample_model_points, translation_error
from uwhandles.metrics.predictions import (
    Matching,
    Predictions,
    load_predictions,
    match_predictions,
    predictions_from_list,
)
from uwhandles.metrics.symmetry import symmetric_rotation_error
from uwhandles.metrics.tables import table_data, to_json, to_latex, to_markdown

__all__ = [
    "ALL",
    "AUC_MAX_THRESHOLD",
    "ROTATION_THRESHOLDS_DEG",
    "TRANSLATION_THRESHOLDS_M",
    "AddsIndex",
    "InstanceErrors",
    "Matching",
    "Predictions",
    "accuracy_curve",
    "add_error",
    "adds_error",
    "evaluate",
    "evaluate_methods",
    "load_predictions",
    "match_predictions",
    "model_points",
    "percent_below",
    "predictions_from_list",
    "sample_model_points",
    "summarize",
    "symmetric_rotation_error",
    "table_data",
    "to_json",
    "to_latex",
    "to_markdown",
    "translation_error",
    "vocap_auc",
]
