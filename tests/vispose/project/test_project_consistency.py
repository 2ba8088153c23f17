"""The consistency figure keeps growing with the error (#27): on a synthetic sequence with the
true camera poses, an object moved 0, 1, 2, 5, 10 and 20 cm off its truth reads a strictly
growing offset (the truncated outline-to-edge mean of ``Problem.scores`` read 4.68 / 5.12 / 5.21
px at 5 / 10 / 20 cm in the user's trial), the in-place pose reads good and 1 cm off does not."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from refine_fixtures import generate, truth_project

from vispose.project.refine import ProjectRefiner
from vispose.project.refine.consistency import GOOD_MATCHED, GOOD_OFFSET_PX, object_consistency

#: No other test generates this sequence.
SEED = 37


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    return generate(tmp_path_factory.mktemp("consistency"), SEED, frames=12)


def test_consistency_grows_with_the_error(sequence):
    project, inputs, truth = truth_project(sequence)
    refiner = ProjectRefiner(project, inputs)
    try:
        oid = 1
        d = np.array([0.6, -0.3, 0.74])
        d /= np.linalg.norm(d)
        figures = []
        for cm in (0, 1, 2, 5, 10, 20):
            T = np.array(truth[oid])
            T[:3, 3] += d * cm / 100
            figures.append(object_consistency(refiner, oid, 6, T))
        offsets = [c.mean_offset_px for c in figures]
        assert all(b > a for a, b in itertools.pairwise(offsets)), offsets
        assert figures[0].good and figures[0].mean_offset_px <= GOOD_OFFSET_PX, figures[0].text()
        assert figures[0].mean_matched >= GOOD_MATCHED
        assert not figures[1].good, figures[1].text()
        assert offsets[-1] > 4 * offsets[2]  # 20 cm is not read like 2 cm (the old figure's cap)
        assert "good" in figures[0].text() and "off" in figures[3].text()
    finally:
        refiner.close()


#: A sequence whose round handle sits on seafloor texture that the shift search alone takes for
#: it (no other test generates it).
TEXTURE_SEED = 61


def test_in_place_reads_no_offset_on_textured_ground(tmp_path_factory, monkeypatch):
    """In place, every object of a sequence over textured ground reads ~0 px in every frame, as
    its matched fraction says: the shift search alone laid the round handle's outline on texture
    88 px away in 2 of its 6 frames (29 px mean, 'off' while 97 % of the outline matched)."""
    from vispose.project.refine import consistency

    project, inputs, truth = truth_project(generate(tmp_path_factory.mktemp("texture"), TEXTURE_SEED, frames=12))
    refiner = ProjectRefiner(project, inputs)
    try:
        searched = []
        for oid, T in truth.items():
            fig = object_consistency(refiner, oid, 6, T)
            assert fig.good and max(fig.offset_px) <= GOOD_OFFSET_PX, (oid, fig.offset_px, fig.matched)
            problem = refiner._problem(oid, refiner.frames_for(oid, 6, T))
            with monkeypatch.context() as m:  # the lowest chamfer cost alone, as before
                m.setattr(consistency, "COST_MARGIN", 0.0)
                m.setattr(consistency, "MATCHED_MARGIN", 1.0)
                searched += [consistency.shift_and_gain(problem, T, item)[0] for item in problem.observations(T, 1.0)]
        # the scene still holds the trap: the lowest cost alone reads a far shift in some frame
        assert max(searched) > 20.0, f"seed {TEXTURE_SEED} no longer has a texture decoy: {searched}"
    finally:
        refiner.close()
