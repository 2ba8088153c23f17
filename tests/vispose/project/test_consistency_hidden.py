"""The consistency figure of a partly hidden object at its true pose (#27 follow-up): where no
image shift clearly lays more of the outline on edges than none does, the frame's offset is
undetermined (left out of the mean and said), not the far shift onto tag or texture edges
that the search found (a soi handle 22 % visible behind an unmodelled occluder read 158 px).
Real errors still read as growing: tests/vispose/project/test_project_consistency.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vispose.project.refine import ProjectRefiner, consistency
from vispose.project.refine.consistency import GOOD_OFFSET_PX, clearly_better, object_consistency

#: A sequence with the preset's occluders, whose whoi handle (id 3) is partly hidden by one in
#: a chosen frame (no other test generates it).
SEED = 73
HIDDEN = 3


def test_what_counts_as_a_clear_gain():
    # in place / at the shift, measured: at the truth behind occluders, then 1-20 cm off
    for at_zero, at_shift in [(0.52, 0.73), (0.49, 0.63), (0.58, 0.73), (0.67, 0.73), (0.81, 0.81)]:
        assert not clearly_better(at_zero, at_shift)
    for at_zero, at_shift in [(0.57, 0.99), (0.33, 0.73), (0.24, 0.66), (0.34, 0.76), (0.21, 0.64)]:
        assert clearly_better(at_zero, at_shift)


@pytest.fixture(scope="module")
def hidden(tmp_path_factory):
    from refine_fixtures import truth_project

    from uwhandles import synth

    out = tmp_path_factory.mktemp("hidden") / f"seq{SEED}"
    synth.generate(out, preset="tiny", frames=12, seed=SEED, scale=0.5, quiet=True)  # with occluders
    return truth_project(out)


def test_partly_hidden_object_at_its_truth_reads_no_large_offset(hidden, monkeypatch):
    project, inputs, truth = hidden
    refiner = ProjectRefiner(project, inputs)
    try:
        fig = object_consistency(refiner, HIDDEN, 6, truth[HIDDEN])
        with monkeypatch.context() as m:  # every far shift taken, as before
            m.setattr(consistency, "clearly_better", lambda at_zero, at_shift: True)
            before = object_consistency(refiner, HIDDEN, 6, truth[HIDDEN])
    finally:
        refiner.close()
    # the trap is still there: the shift search alone reads a far shift in some frame
    assert max(before.offset_px) > 20.0, f"seed {SEED} no longer hides the handle: {before.offset_px}"
    finite = [o for o in fig.offset_px if math.isfinite(o)]
    assert fig.n_undetermined >= 1 and len(finite) >= 3, fig.offset_px
    assert max(finite) <= GOOD_OFFSET_PX and fig.good, fig.text()
    assert f"no shift clearly lays more of its outline on edges in {fig.n_undetermined} of 6 frames" in fig.text()
    undetermined = [o for o, u in zip(fig.offset_px, fig.undetermined, strict=True) if u]
    assert all(np.isnan(undetermined))
