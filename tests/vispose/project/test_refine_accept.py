"""Refine's rounds and the acceptance test's held-out gap (issue 27).

* A round that ends near where the last one did is followed by full-resolution rounds alone: the
  coarse levels of a thin handle pull it a few degrees off the full-resolution optimum again, and
  a start that converged that way was reverted as "still moving" (a WHOI handle on seed 57).
* A pose fitted in one frame and 30-40 mm off along that frame's viewing ray, from a start 30
  degrees off, scores lower on the held-out frames than the start did (it is less wrong there),
  so the gain tests alone keep it though its ADD-S got worse; the held-out frames fit it far
  worse than its own frame, which the gap test (:data:`~vispose.project.refine.accept.GAP_RATIO`)
  turns down, while a right fit is still kept.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from place_fixtures import PLACE_TEST_SEED, tag_map_project, turned_about_up
from refine_fixtures import adds_m, generate

from vispose.project.refine import ProjectRefiner, RefineOptions, api
from vispose.project.refine.accept import check_change
from vispose.project.refine.options import mean_finite
from vispose.transforms import rotvec_to_matrix


def _turned(T: np.ndarray, deg: float, shift_m: float) -> np.ndarray:
    out = np.array(T)
    out[:3, :3] = rotvec_to_matrix(np.array([0.0, 0.0, math.radians(deg)])) @ out[:3, :3]
    out[:3, 3] += [shift_m, 0.0, 0.0]
    return out


def test_rounds_from_near_their_end_run_at_full_resolution_and_settle(monkeypatch):
    """The moves of the seed-57 WHOI start (21 mm, then 1.1 mm / 1.6 deg, then 1.1 mm / 3.9 deg at
    full resolution, then 0.07 mm): settled, the last two rounds the finest level alone."""
    refiner = ProjectRefiner.__new__(ProjectRefiner)
    refiner.options = RefineOptions()
    monkeypatch.setattr(refiner, "_problem", lambda *_a: SimpleNamespace(options=refiner.options))
    T0 = np.eye(4)
    moves = [(0.0, 0.021), (1.6, 0.0011), (3.9, 0.0011), (0.06, 0.00007)]
    seen = []

    def fake_solve(problem, T):
        deg, m = moves[len(seen)]
        seen.append(problem.options)
        return _turned(T, deg, m), [0.84 - 0.1 * len(seen)]

    monkeypatch.setattr(api, "solve", fake_solve)
    T, scores, settled = refiner._rounds(1, [0, 1], T0, [2.0])
    assert settled and len(seen) == 4, (settled, len(seen))
    assert [o.scales for o in seen] == [(0.5, 0.5, 1.0), (0.5, 0.5, 1.0), (1.0,), (1.0,)]
    assert all(o.search_m == 0.0 and not o.shift_first for o in seen[2:])
    assert scores == [0.84 - 0.4] and not np.array_equal(T, T0)
    # a later round that gains less than MIN_GAIN_PX but some is kept, and the rounds settle
    seen.clear()
    moves[:] = [(0.0, 0.021), (1.5, 0.001), (1.5, 0.001)]

    def small_gain(problem, T):
        deg, m = moves[len(seen)]
        seen.append(problem.options)
        return _turned(T, deg, m), [1.0 - 0.01 * len(seen)]

    monkeypatch.setattr(api, "solve", small_gain)
    T, scores, settled = refiner._rounds(1, [0, 1], T0, [2.0])
    assert settled and scores == [0.98] and len(seen) == 2, (settled, scores, len(seen))


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("accept"), PLACE_TEST_SEED, frames=24)


@pytest.mark.slow
def test_a_pose_fitted_in_one_frame_off_along_its_ray_is_reverted(sequence):
    project, inputs, truth, _ = tag_map_project(sequence, with_objects=True)
    refiner = ProjectRefiner(project, inputs, RefineOptions())
    try:
        fooled = 0
        cases = 0
        for oid in (1, 3):
            model, T = truth[oid]
            fit = refiner.frames_for(oid)
            before = turned_about_up(inputs, model, T, 30.0)
            # a right fit over its frames is kept with its own score given
            after_right = mean_finite(refiner.scores(oid, fit, T))
            gain = mean_finite(refiner.scores(oid, fit, before)) - after_right
            right = check_change(
                refiner, oid, before, T, fit, tags=refiner.tag_map(), fit_gain_px=gain, fit_after_px=after_right
            )
            assert right.kept, right
            for i in fit[:3]:
                ray = T[:3, 3] - inputs.world_T_cam[i][:3, 3]
                after = np.array(T)
                after[:3, 3] -= 0.03 * ray / np.linalg.norm(ray)  # toward the camera: off the plate
                adds = adds_m(inputs, model, T, before, after)
                assert adds[1] > adds[0]
                fb, fa = (mean_finite(refiner.scores(oid, [i], P)) for P in (before, after))
                old = check_change(refiner, oid, before, after, [i], tags=refiner.tag_map(), fit_gain_px=fb - fa)
                new = check_change(
                    refiner, oid, before, after, [i], tags=refiner.tag_map(), fit_gain_px=fb - fa, fit_after_px=fa
                )
                cases += 1
                fooled += old.kept and old.held_after_px < old.held_before_px
                assert not new.kept, (oid, i, new)
                if old.kept:  # what turned it down is the gap
                    assert "held-out frames fit" in new.reason and "against" in new.reason, new
        assert cases == 6 and fooled >= 1, fooled  # the gain tests alone kept at least one
    finally:
        refiner.close()
