"""The tag-SLAM solver's Gauss-Newton driver (:func:`optimize`) and its step (:class:`NewtonStep`):
one fixed ordering, exact even where a loosely held prior direction makes GTSAM's Cholesky call
the system indeterminate; and what GTSAM's "indeterminant system" errors name
(:func:`indeterminate`). Used by :func:`vispose.tagslam.rig_graph.solve_rig`, the one solver."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from vispose.tagslam.problem import NCAM
from vispose.typing import F64

#: Information (1 / sigma^2, SI units) of the temporary damping on loosely held directions.
_DAMPING = 1e6
_KEY_RE = re.compile(r"Symbol:\s*([a-zA-Z])(\d+)")


def indeterminate(exc: RuntimeError) -> tuple[str, int] | None:
    """What GTSAM's "indeterminant system" error names: ``("frame", index)`` for a rig (stamp) key
    (``x``), ``("tag", id)`` for a tag pose or corner key (``p``, ``w``, ``l``), ``("moving",
    NMOV s + k)`` for moving body ``k`` at stamp ``s`` (``d``, ``r``, ``v``); None when the error
    names no such variable."""
    m = _KEY_RE.search(str(exc))
    if m is None:
        return None
    sym, idx = m.group(1), int(m.group(2))
    if sym == "x":
        return "frame", idx
    if sym in ("p", "w", "l"):
        return "tag", idx if sym == "p" else idx // 4
    if sym in ("d", "r", "v"):  # a moving body's pose at a stamp (rig_graph.moving_keys): NMOV s + k
        return "moving", idx if sym != "v" else idx // NCAM
    return None


class NewtonStep:
    """The Gauss-Newton step of a linearized graph, solved by multifrontal Cholesky in one fixed
    COLAMD ordering.

    A direction the graph holds only loosely (a tag prior of 1 rad that alone fixes the map's
    rotation about the vertical, as in TagSLAM's test_20) leaves the information matrix ``H`` so
    badly conditioned that GTSAM's Cholesky refuses it as indeterminate (its equilibrated
    condition check), although it is positive definite. Then those ``damped`` directions
    (``(key, tangent dims)``, ``E`` selecting them) get an auxiliary variable ``z`` and the factor
    ``sqrt(d) (E delta - z)``, eliminated last: eliminating ``delta`` first works on the well
    conditioned ``M = H + d E^T E``, and marginalising ``z`` out removes the damping exactly
    (``min_z`` of the factor is 0), so the step and the marginals are those of ``H`` itself.
    Should even the small ``z`` block be refused, the step comes from QR (``gtsam.EliminateQR``,
    on the Jacobian, whose condition number is the square root of ``H``'s): the same step, but
    measured 10 times slower (a 60-stamp rig with test_20's loose tag: 12.2 s CPU against 1.2 s;
    test_20 itself: unfinished after 3.4 CPU minutes against 20 s), so it is the last resort, and
    its marginals may be refused (they are then reported as skipped).
    """

    def __init__(self, graph: Any, damped: Sequence[tuple[int, Sequence[int]]] = ()) -> None:
        import gtsam

        self.ordering = gtsam.Ordering.Colamd(gtsam.VariableIndex(graph))
        self.damped = [(k, list(d)) for k, d in damped if len(d)]
        self.active = False  # damping in use (switched on by the first indeterminate system)
        self.qr = False  # the auxiliary block was refused too: QR steps
        self._aux_keys = [int(gtsam.symbol("z", j)) for j in range(len(self.damped))]
        self._aux_ordering: Any = None

    def solve(self, lin: Any) -> Any:
        import gtsam

        if not self.active:
            try:
                return lin.optimize(self.ordering)
            except RuntimeError as exc:
                if not self.damped or indeterminate(exc) is None:
                    raise
                self.active = True
        if not self.qr:
            try:
                return self._augmented(lin).optimize(self._aux_order())
            except RuntimeError as exc:
                if indeterminate(exc) is None:
                    raise
                self.qr = True
        return lin.optimize(self.ordering, gtsam.EliminateQR)

    def marginal_covariances(self, graph: Any, values: Any, keys: Sequence[int]) -> dict[int, F64]:
        """Marginal covariances (tangent space) of ``keys`` at ``values``, through the same path
        as the steps (plain Cholesky, the damped system, or QR). Every other variable is
        eliminated first and the joint information of ``keys`` (and of the damping's auxiliary
        variables) left is inverted at once (:func:`joint_marginals`): one elimination,
        exact, instead of a Bayes-tree query per key (test_20's 107 tags and extrinsics behind
        3,000 odometry-linked stamps: 1.2 s against 2.3 s CPU, and closer to QR: tag 45's loose
        rotation sigma 0.989 rad against 0.962, QR 1.000). Where the joint block would be
        over :data:`MAX_JOINT_DIMS` (or its elimination is refused), per key from the Bayes tree
        (``gtsam.Marginals`` when nothing is damped)."""
        import gtsam

        lin = graph.linearize(values)
        system = self._augmented(lin) if self.active and not self.qr else lin
        aux = [(z, len(d)) for z, (_, d) in zip(self._aux_keys, self.damped)] if self.active and not self.qr else []
        how = (gtsam.EliminateQR,) if self.qr else ()  # else GTSAM's default (Cholesky)
        try:
            joint = joint_marginals(system, values, list(keys), aux, how)
        except (RuntimeError, np.linalg.LinAlgError):  # refused in this ordering: per key, as before
            joint = None
        if joint is not None:
            return joint
        if not self.active:
            marg = gtsam.Marginals(graph, values)
            return {k: np.asarray(marg.marginalCovariance(k)) for k in keys}
        order = self.ordering if self.qr else self._aux_order()
        bt = system.eliminateMultifrontal(order, *how)
        return {k: np.asarray(bt.marginalCovariance(k)) for k in keys}

    def _aux_order(self) -> Any:
        import gtsam

        if self._aux_ordering is None:
            order = gtsam.Ordering()
            for i in range(self.ordering.size()):
                order.push_back(self.ordering.at(i))
            for z in self._aux_keys:
                order.push_back(z)
            self._aux_ordering = order
        return self._aux_ordering

    def _augmented(self, lin: Any) -> Any:
        import gtsam

        g = gtsam.GaussianFactorGraph()
        g.push_back(lin)
        for (key, ds), z in zip(self.damped, self._aux_keys):
            n = len(ds)
            A = np.zeros((n, 6))
            A[np.arange(n), ds] = np.sqrt(_DAMPING)
            g.push_back(
                gtsam.JacobianFactor(
                    key, A, z, -np.sqrt(_DAMPING) * np.eye(n), np.zeros(n), gtsam.noiseModel.Unit.Create(n)
                )
            )
        return g


#: Largest joint block (tangent dimensions) :func:`joint_marginals` inverts densely.
MAX_JOINT_DIMS = 3000


def joint_marginals(
    system: Any, values: Any, keys: Sequence[int], aux: Sequence[tuple[int, int]], how: tuple[Any, ...] = ()
) -> dict[int, F64] | None:
    """The marginal covariances of the pose ``keys`` of a linear ``system``: every variable but
    ``keys`` and ``aux`` (``(key, dims)`` of auxiliary variables, marginalised out as well)
    eliminated first (COLAMD, those last), the information left on them (their exact joint
    marginal information, the Schur complement) inverted densely; ``how``: the elimination
    function (``(gtsam.EliminateQR,)``), else GTSAM's default. None where that block would
    be over :data:`MAX_JOINT_DIMS` or a key is not a pose in ``values``."""
    import gtsam

    n = 6 * len(keys)
    if not keys or len(set(keys)) != len(keys) or n + sum(d for _, d in aux) > MAX_JOINT_DIMS:
        return None
    if not all(values.exists(k) for k in keys):
        return None
    last = [*keys, *(k for k, _ in aux)]
    order = gtsam.Ordering.ColamdConstrainedLastGaussianFactorGraph(system, gtsam.KeyVector(last), False)
    keep, first, joint = set(last), gtsam.Ordering(), gtsam.Ordering()
    for i in range(order.size()):
        if order.at(i) not in keep:
            first.push_back(order.at(i))
    for k in last:
        joint.push_back(k)
    _, rest = system.eliminatePartialMultifrontal(first, *how)
    info, _ = rest.hessian(joint)
    if info.shape != (n + sum(d for _, d in aux),) * 2:
        return None
    cov = np.linalg.inv(info)
    return {k: cov[6 * i : 6 * i + 6, 6 * i : 6 * i + 6].copy() for i, k in enumerate(keys)}


def optimize(
    graph: Any,
    values: Any,
    max_iterations: int = 100,
    relative_tol: float = 1e-7,
    gn_iterations: int = 25,
    step: NewtonStep | None = None,
    stop_below: float = -math.inf,
) -> tuple[Any, int, float]:
    r"""Gauss-Newton from the (good) initial values, Levenberg-Marquardt where it fails; returns the
    optimum, the iterations and the error at the initial values.

    The rigid corner ties make the problem stiff: LM's first trial steps raise the error, so it
    keeps a large damping and crawls (100 iterations on 3,000 frames), while Gauss-Newton
    converges in 3-5. A Gauss-Newton result worse than the start (or not finite) is discarded.
    ``gn_iterations=0``: Levenberg-Marquardt only (the solver before this change). The
    Gauss-Newton loop is ours (:class:`NewtonStep`, one COLAMD ordering for all iterations):
    GTSAM's ``GaussNewtonOptimizer.iterate`` took 30 s a step on test_20's rig graph where
    linearize + eliminate take 2 s (its Python ``CustomFactor``\ s are called from its threads).
    ``stop_below``: the first Gauss-Newton iterate whose error is below it is returned, for a
    caller that only asks whether the optimum's error is below that bound (it is at most the
    error of every iterate; this driver keeps the best, and Levenberg-Marquardt only descends).
    """
    import gtsam

    start = graph.error(values)
    if gn_iterations > 0 and step is None:
        step = NewtonStep(graph)
    best, best_err, prev = values, start, start
    current = values
    try:
        for it in range(1, gn_iterations + 1):
            assert step is not None
            delta = step.solve(graph.linearize(current))
            current = current.retract(delta)  # the first step may overshoot; keep going
            err = graph.error(current)
            if not np.isfinite(err):
                break
            if err < best_err:
                best, best_err = current, err
            if err < stop_below:
                return current, it, float(start)
            if it >= 2 and abs(prev - err) <= relative_tol * max(prev, 1e-12):
                return best, it, float(start)
            prev = err
    except RuntimeError as exc:
        if indeterminate(exc) is not None:
            raise
    values = best  # not converged: Levenberg-Marquardt from the best point so far
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(relative_tol)
    params.setAbsoluteErrorTol(1e-9)
    lm = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    result = lm.optimize()
    return result, int(lm.iterations()), float(start)


__all__ = ["MAX_JOINT_DIMS", "NewtonStep", "indeterminate", "joint_marginals", "optimize"]
