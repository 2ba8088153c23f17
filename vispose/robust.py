"""The Huber loss and its weight: the one definition the refiners and tag SLAM use.

For a residual ``r`` and threshold ``k`` (same units), with ``a = |r|``:

* the loss ``rho(r) = a^2 / 2`` for ``a <= k``, else ``k a - k^2 / 2`` (GTSAM's
  ``mEstimator.Huber`` error, quadratic near zero, linear beyond ``k``);
* the weight ``w(r) = 1`` for ``a <= k``, else ``k / a``: the iteratively reweighted least-squares
  weight (``rho'(r) / r``) of a Gauss-Newton or Levenberg-Marquardt step.

NaN residuals give NaN (callers mask them). GTSAM's own noise models stay GTSAM's.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from vispose.typing import F64


def huber_loss(r: ArrayLike, k: float) -> F64:
    """The Huber loss ``rho`` of each residual (see the module docstring)."""
    a = np.abs(np.asarray(r, dtype=np.float64))
    return np.where(a <= k, 0.5 * a * a, k * a - 0.5 * k * k)


def huber_weight(r: ArrayLike, k: float) -> F64:
    """The Huber weight of each residual: 1 up to ``k``, ``k / |r|`` beyond."""
    a = np.abs(np.asarray(r, dtype=np.float64))
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))


__all__ = ["huber_loss", "huber_weight"]
