"""The label uncertainty that ``vispose project place`` and ``refine`` print and save
(:mod:`vispose.project.uncertainty`): the click solve's, with its depth warning, and the
outline fit's of each refined object."""

from __future__ import annotations

from typing import Any


def click_sigma(inputs: Any, model: str, fit: Any, poses: dict[str, Any]) -> Any:
    """The click solve's label uncertainty, printed with a depth warning where it is loose."""
    import numpy as np

    from vispose.project.uncertainty import camera_covariances, click_uncertainty, depth_warning

    lo, hi = np.asarray(inputs.model_info(model).load_mesh().bounds, dtype=np.float64)
    unc = click_uncertainty(
        inputs.camera, fit, poses, centre_obj=(lo + hi) / 2, camera_cov=camera_covariances(inputs.quality)
    )
    print(f"label uncertainty: {unc.text()}")
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    used = sorted({c.image for c in fit.clicks})
    warning = depth_warning(unc, inputs.camera, poses, fit.world_T_obj, corners, used)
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
