"""The Gauss-Newton step of a linearized factor graph in one fixed ordering, exact even where a
loosely held prior direction makes GTSAM's Cholesky call the system indeterminate (see
:class:`NewtonStep`). Used by the one-camera graph (:mod:`vispose.tagslam.graph`) and the rig
graph (:mod:`vispose.tagslam.rig_graph`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from vispose.tagslam.graph_cov import indeterminate
from vispose.typing import F64

#: Information (1 / sigma^2, SI units) of the temporary damping on loosely held directions.
_DAMPING = 1e6


def _damping_factor(dims: Sequence[tuple[int, Sequence[int]]], beta: F64) -> Any:
    """Linear factors ``sqrt(d) * delta_key[dims] = beta[rows]`` over the damped directions."""
    import gtsam

    graph, row = gtsam.GaussianFactorGraph(), 0
    for key, ds in dims:
        A = np.zeros((len(ds), 6))
        A[np.arange(len(ds)), list(ds)] = np.sqrt(_DAMPING)
        b = np.asarray(beta[row : row + len(ds)], dtype=np.float64)
        graph.push_back(gtsam.JacobianFactor(key, A, b, gtsam.noiseModel.Unit.Create(len(ds))))
        row += len(ds)
    return graph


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
    Should even the small ``z`` block be refused, the step comes from ``M`` and the
    Sherman-Morrison-Woodbury identity ``H^-1 g = M^-1 g + W (I - U^T W)^-1 U^T M^-1 g``
    (``U = sqrt(d) E^T``, ``W = M^-1 U``: one extra solve per damped direction).
    """

    def __init__(self, graph: Any, damped: Sequence[tuple[int, Sequence[int]]] = ()) -> None:
        import gtsam

        self.ordering = gtsam.Ordering.Colamd(gtsam.VariableIndex(graph))
        self.damped = [(k, list(d)) for k, d in damped if len(d)]
        self.active = False  # damping in use (switched on by the first indeterminate system)
        self.woodbury = False  # the auxiliary block was refused too: Woodbury solves
        self.W: list[Any] = []
        self.C: F64 = np.zeros((0, 0))
        self._aux_keys = [int(gtsam.symbol("z", j)) for j in range(len(self.damped))]
        self._aux_ordering: Any = None

    def solve(self, lin: Any) -> Any:
        if not self.active:
            try:
                return lin.optimize(self.ordering)
            except RuntimeError as exc:
                if not self.damped or indeterminate(exc) is None:
                    raise
                self.active = True
        if not self.woodbury:
            try:
                return self._augmented(lin).optimize(self._aux_order())
            except RuntimeError as exc:
                if indeterminate(exc) is None:
                    raise
                self.woodbury = True
        return self._woodbury(lin)

    def marginal_covariances(self, graph: Any, values: Any, keys: Sequence[int]) -> dict[int, F64]:
        """Marginal covariances (tangent space) of ``keys`` at ``values``, through the same path
        as the steps (plain ``gtsam.Marginals`` unless the damping is in use)."""
        import gtsam

        if not self.active:
            marg = gtsam.Marginals(graph, values)
            return {k: np.asarray(marg.marginalCovariance(k)) for k in keys}
        lin = graph.linearize(values)
        if not self.woodbury:
            bt = self._augmented(lin).eliminateMultifrontal(self._aux_order())
            return {k: np.asarray(bt.marginalCovariance(k)) for k in keys}
        self._woodbury(lin)  # W at this linearization
        g = gtsam.NonlinearFactorGraph(graph)
        g.push_back(self.damping_graph(values))
        marg = gtsam.Marginals(g, values)
        out = {}
        for k in keys:
            Wk = np.stack([np.asarray(w.at(k)) for w in self.W], axis=1)
            out[k] = np.asarray(marg.marginalCovariance(k)) + Wk @ self.C @ Wk.T
        return out

    # -- the auxiliary-variable form --------------------------------------------------------------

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

    # -- Woodbury ---------------------------------------------------------------------------------

    def _solve_with(self, lin: Any, beta: F64) -> Any:
        import gtsam

        g = gtsam.GaussianFactorGraph()
        g.push_back(lin)
        g.push_back(_damping_factor(self.damped, beta))
        return g.optimize(self.ordering)

    def _rows(self, v: Any) -> F64:
        return np.concatenate([np.asarray(v.at(k))[d] for k, d in self.damped])

    def _woodbury(self, lin: Any) -> Any:
        k = sum(len(d) for _, d in self.damped)
        s0 = self._solve_with(lin, np.zeros(k))
        self.W = [self._solve_with(lin, np.eye(k)[j]).subtract(s0) for j in range(k)]
        UtW = np.sqrt(_DAMPING) * np.stack([self._rows(w) for w in self.W], axis=1)
        self.C = np.linalg.inv(np.eye(k) - UtW)
        c = self.C @ (np.sqrt(_DAMPING) * self._rows(s0))
        step = s0
        for j in range(k):
            step = step.add(self.W[j].scale(float(c[j])))
        return step

    def damping_graph(self, values: Any) -> Any:
        """The damping as nonlinear priors at ``values`` (for ``gtsam.Marginals`` of ``M``)."""
        import gtsam

        out = gtsam.NonlinearFactorGraph()
        for key, d in self.damped:
            prec = np.full(6, 1e-12)
            prec[d] = _DAMPING
            out.add(gtsam.PriorFactorPose3(key, values.atPose3(key), gtsam.noiseModel.Diagonal.Precisions(prec)))
        return out


def optimize(
    graph: Any,
    values: Any,
    max_iterations: int = 100,
    relative_tol: float = 1e-7,
    gn_iterations: int = 25,
    step: NewtonStep | None = None,
) -> tuple[Any, int]:
    r"""Gauss-Newton from the (good) initial values, Levenberg-Marquardt where it fails.

    The rigid corner ties make the problem stiff: LM's first trial steps raise the error, so it
    keeps a large damping and crawls (100 iterations on 3,000 frames), while Gauss-Newton
    converges in 3-5. A Gauss-Newton result worse than the start (or not finite) is discarded.
    ``gn_iterations=0``: Levenberg-Marquardt only (the solver before this change). The
    Gauss-Newton loop is ours (:class:`NewtonStep`, one COLAMD ordering for all iterations):
    GTSAM's ``GaussNewtonOptimizer.iterate`` took 30 s a step on test_20's rig graph where
    linearize + eliminate take 2 s (its Python ``CustomFactor``\ s are called from its threads).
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
            if it >= 2 and abs(prev - err) <= relative_tol * max(prev, 1e-12):
                return best, it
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
    return result, int(lm.iterations())


__all__ = ["NewtonStep", "optimize"]
