"""The label uncertainty that ``vispose project place`` and ``refine`` print and save
(:mod:`vispose.project.uncertainty`): the click solve's, with its depth warning, and the
outline fit's of each refined object."""

from __future__ import annotations

from typing import Any


def click_sigma(inputs: Any, model: str, fit: Any, poses: dict[str, Any], camera_cov: Any = None) -> Any:
    """The click solve's label uncertainty, printed with a depth warning where it is loose
    (:func:`vispose.project.uncertainty.click_label_uncertainty`, as the annotator shows it;
    ``camera_cov``: the clicked frames' camera covariances where not tag SLAM's own, e.g. on a
    moving body)."""
    from vispose.project.uncertainty import click_label_uncertainty

    bounds = inputs.model_info(model).load_mesh().bounds
    unc, warning = click_label_uncertainty(inputs, fit, poses, bounds, camera_cov)
    print(f"label uncertainty: {unc.text()}")
    if warning:
        print(f"warning: {warning}")
    return unc


def refined_sigmas(refiner: Any, results: Any, frames: int) -> dict[int, Any]:
    """The label uncertainty of each object refine moved, from its outline fit there (a
    PoseUncertainty; of an object on a moving body, of its ``body_T_obj`` in the body's frame,
    as the click solve's), or why there is none (a line); on the refiner that refined them
    (:func:`vispose.project.refine.refine_objects`'s ``then``)."""
    from vispose.project.refine.consistency import fitted_uncertainty
    from vispose.project.uncertainty import camera_covariances

    cov = camera_covariances(refiner.inputs.quality)
    out = {}
    for r in results:  # given only where the consistency figure (not what refine fits) is good
        if r.moved_m or r.turned_rad:  # a mounted object's: of its body_T_obj, in the body's frame
            fig, unc = fitted_uncertainty(refiner, r.object_id, frames, r.world_T_obj, cov)
            out[r.object_id] = unc if unc is not None else f"not given: consistency {fig.text()}"
    return out


__all__ = ["click_sigma", "refined_sigmas"]
