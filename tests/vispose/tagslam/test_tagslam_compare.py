"""The trajectory comparison of bench/tagslam_suite.py and the regression tests
(vispose.tagslam.compare) on synthetic pairs with known offsets."""

from __future__ import annotations

import numpy as np
import pytest

from vispose.tagslam.compare import compare_trajectories
from vispose.transforms import make_T, rotvec_to_matrix


def _circle(n: int) -> dict[int, np.ndarray]:
    out = {}
    for k in range(n):
        a = 2 * np.pi * k / n
        out[1_000_000_000 + k * 100_000_000] = make_T(rotvec_to_matrix([0, 0, a]), [np.cos(a), np.sin(a), 0.1 * k])
    return out


def test_known_offset_gives_known_figures() -> None:
    ref = _circle(50)
    shift = make_T(rotvec_to_matrix([np.radians(0.3), 0, 0]), [0.0, 0.0, 0.0])
    ours = {s: T @ shift @ make_T(np.eye(3), [0.004, 0.0, 0.003]) for s, T in list(ref.items())[:40]}
    cmp = compare_trajectories(ours, ref, align=False)
    assert cmp.n_ref == 50 and cmp.n_common == 40 and cmp.posed == pytest.approx(0.8)
    f = cmp.figures()
    assert f["pos_median_mm"] == pytest.approx(5.0, abs=1e-3)  # |(4, 0, 3)| mm in the body frame
    assert f["ang_median_deg"] == pytest.approx(0.3, abs=1e-4)
    assert f["posed_pct"] == 80.0 and not cmp.passes()  # 80 % posed < 98 %
    full = {s: T @ make_T(np.eye(3), [0.004, 0.0, 0.003]) for s, T in ref.items()}
    assert compare_trajectories(full, ref, align=False).passes()


def test_rigid_alignment_only_when_asked() -> None:
    ref = _circle(30)
    world = make_T(rotvec_to_matrix([0.2, -0.1, 0.5]), [1.0, -2.0, 0.5])
    ours = {s: world @ T for s, T in ref.items()}
    raw = compare_trajectories(ours, ref, align=False)
    assert np.median(raw.position_m) > 0.5 and not raw.passes()
    al = compare_trajectories(ours, ref, align=True)
    assert al.aligned and float(np.max(al.position_m)) < 1e-9 and float(np.max(al.angle_deg)) < 1e-6


def test_nothing_in_common() -> None:
    cmp = compare_trajectories({}, _circle(5), align=True)
    assert cmp.n_common == 0 and not cmp.aligned and not cmp.passes()
    assert cmp.figures()["pos_median_mm"] is None
