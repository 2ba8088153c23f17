"""The label uncertainty that ``vispose project place`` and ``refine`` print and save
(:mod:`vispose.project.uncertainty`): the click solve's, with its depth warning, and the
outline fit's of each refined object."""

from __future__ import annotations

from typing import Any


def click_sigma(inputs: Any, model: str, fit: Any, poses: dict[str, Any]) -> Any:
    """The click solve's label uncertainty, printed with a depth warning where it is loose
    (:func:`vispose.project.uncertainty.click_label_uncertainty`, as the annotator shows it)."""
    from vispose.project.uncertainty import click_label_uncertainty

    unc, warning = click_label_uncertainty(inputs, fit, poses, inputs.model_info(model).load_mesh().bounds)
    print(f"label uncertainty: {unc.text()}")
    if warning:
        print(f"warning: {warning}")
    return unc


def refined_sigmas(project: Any, inputs: Any, results: Any, frames: int) -> dict[int, Any]:
    """The label uncertainty of each object refine moved, from its outline fit there (a
    PoseUncertainty), or why there is none (a line)."""
    from vispose.project.refine import ProjectRefiner
    from vispose.project.refine.consistency import fitted_uncertainty
    from vispose.project.uncertainty import camera_covariances

    moved = [r for r in results if r.moved_m or r.turned_rad]
    if not moved:
        return {}
    work = project.copy()
    for r in results:
        work.set_world_T_obj(r.object_id, r.world_T_obj)
    refiner = ProjectRefiner(work, inputs)
    out = {}
    try:
        cov = camera_covariances(inputs.quality)
        for r in moved:  # given only where the consistency figure (not what refine fits) is good
            fig, unc = fitted_uncertainty(refiner, r.object_id, frames, r.world_T_obj, cov)
            out[r.object_id] = unc if unc is not None else f"not given: consistency {fig.text()}"
    finally:
        refiner.close()
    return out


__all__ = ["click_sigma", "refined_sigmas"]
