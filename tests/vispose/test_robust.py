"""The one Huber loss and weight (vispose.robust) against the formula and GTSAM's own Huber."""

from __future__ import annotations

import numpy as np
import pytest

from vispose.robust import huber_loss, huber_weight

R = np.array([-7.5, -2.0, -1.5, -0.3, 0.0, 0.3, 1.5, 1.5000001, 2.0, 7.5, 1e9])


@pytest.mark.parametrize("k", [0.5, 1.0, 1.5, 2.0])
def test_huber_against_the_formula(k):
    a = np.abs(R)
    loss = np.array([0.5 * x * x if x <= k else k * x - 0.5 * k * k for x in a])
    weight = np.array([1.0 if x <= k else k / x for x in a])
    np.testing.assert_array_equal(huber_loss(R, k), loss)
    np.testing.assert_array_equal(huber_weight(R, k), weight)
    # the weight is rho'(r) / r (iteratively reweighted least squares), away from r = 0
    h = 1e-6
    r = R[(np.abs(R) > 1e-3) & (np.abs(np.abs(R) - k) > 1e-3) & (np.abs(R) < 1e6)]
    slope = (huber_loss(r + h, k) - huber_loss(r - h, k)) / (2 * h)
    np.testing.assert_allclose(slope / r, huber_weight(r, k), rtol=1e-6)


def test_huber_equals_gtsams():
    gtsam = pytest.importorskip("gtsam")
    for k in (1.0, 1.5):
        ref = gtsam.noiseModel.mEstimator.Huber.Create(k)
        np.testing.assert_allclose(huber_loss(R, k), [ref.loss(float(x)) for x in R], rtol=1e-12)
        np.testing.assert_allclose(huber_weight(R[R != 0], k), [ref.weight(float(x)) for x in R[R != 0]], rtol=1e-12)


def test_nan_stays_nan_and_zero_has_full_weight():
    assert np.isnan(huber_loss(np.array([np.nan]), 1.0)[0]) and np.isnan(huber_weight(np.array([np.nan]), 1.0)[0])
    assert huber_weight(np.zeros(3), 1.0).tolist() == [1.0, 1.0, 1.0] and huber_loss(np.zeros(2), 1.0).tolist() == [
        0.0,
        0.0,
    ]
